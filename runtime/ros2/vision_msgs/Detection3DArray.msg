# vision_msgs/Detection3DArray (ROS 2 vision_msgs 4.x, Apache-2.0, ros-perception/vision_msgs).
# A list of 3D detections, for a multi-object 3D detector.

std_msgs/Header header

Detection3D[] detections
