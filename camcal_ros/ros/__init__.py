"""camcal_ros.ros: the rclpy layer over :mod:`camcal_ros.core`.

Modules:
    conversions   ROS messages <-> numpy arrays and core values (the only place
                  that knows both message types and the core's types)
    qos           the QoS profiles the node offers and requests, spelled out once
    tf_publisher  a static-transform publisher that *takes* a node (as tf2_ros's
                  StaticTransformBroadcaster does)
    frame_queue   bounded latest-frame hand-off from callbacks to the detection worker
    calibration_url  camera_info_manager-style URLs (file://, package://, ${NAME}, ${ROS_HOME})
    executor      NodeExecutor: input callbacks inline in the spinning thread, the rest in a pool
    message_loss  messages an input never received, from publisher sequence-number gaps
    parameter_descriptors  ROS parameter descriptors of the node's parameters
    node          ``CalibrationNode`` and the ``camcal_node`` entry point

Importing this package does not import rclpy; its modules do.
"""
