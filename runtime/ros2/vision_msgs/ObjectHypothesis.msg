# vision_msgs/ObjectHypothesis (ROS 2 vision_msgs 4.x, Apache-2.0, ros-perception/vision_msgs).

string class_id

float64 score
