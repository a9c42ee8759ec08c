# vision_msgs/ObjectHypothesisWithPose (ROS 2 vision_msgs 4.x, Apache-2.0, ros-perception/vision_msgs).

ObjectHypothesis hypothesis

geometry_msgs/PoseWithCovariance pose
