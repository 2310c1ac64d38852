"""The ROS 2 / PX4 link (issue 20): the px4_msgs messages (:mod:`.px4_msgs`), the mapping of the
model's inputs to PX4's servos and motors (:mod:`.mixer`), the DDS link on the ROS 2 topic names
(:mod:`.dds`), the software-in-the-loop vehicle (:mod:`.sitl`, ``energympc sitl``), the
controller flying against it in real time (:mod:`.fly`, ``energympc fly``) and the ROS 2 bag of
what passed (:mod:`.bag`)."""
