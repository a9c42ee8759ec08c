# vision_msgs/Detection3D (ROS 2 vision_msgs 4.x, Apache-2.0, ros-perception/vision_msgs).
# A 3D detection result: class hypotheses with poses, and the box around the object.

std_msgs/Header header

ObjectHypothesisWithPose[] results

BoundingBox3D bbox

string id
