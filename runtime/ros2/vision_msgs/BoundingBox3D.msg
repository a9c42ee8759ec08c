# vision_msgs/BoundingBox3D (ROS 2 vision_msgs 4.x, Apache-2.0, ros-perception/vision_msgs).
# The box's centre pose (position and orientation) and its size in metres along its own axes.

geometry_msgs/Pose center

geometry_msgs/Vector3 size
