"""camcal_ros.ros: the rclpy layer over :mod:`camcal_ros.core`.

Modules:
    node          ``CalibrationNode`` (a short composition of the modules below) and ``camcal_node``
    parameters    declaring and validating the node's parameters, at once
    parameter_sources  what the command line and parameter_overrides give (typos, unmatched params files)
    parameter_descriptors  ROS parameter descriptors of the node's parameters
    inputs        input subscriptions, adaptive QoS, wrong-type publishers
    pipeline      the thread that owns the session's inputs and the journal (one queue in)
    journal_keeper  the node's journal: opened at the first view, honest about the disk
    outputs       CameraInfo, ~/extrinsic, /tf_static, ~/coverage, ~/status, and the output thread
    services      calibrate, reset, save, commit
    status        how a calibration and ~/status are worded (rendered from codes and values)
    resume        what the node starts from (and what it leaves unused)
    frame_names   TF frame names from parameters, else from the accepted views
    stats         counters and kept warnings shared by the threads
    conversions   ROS messages <-> numpy arrays and core values (the only place
                  that knows both message types and the core's types)
    qos           the QoS profiles the node offers and requests, spelled out once
    tf_publisher  a static-transform publisher that *takes* a node (as tf2_ros's
                  StaticTransformBroadcaster does)
    calibration_url  camera_info_manager-style URLs (file://, package://, ${NAME}, ${ROS_HOME})
    executor      NodeExecutor: input callbacks inline in the spinning thread, the rest in a pool
    message_loss  messages an input never received, from publisher sequence-number gaps

Importing this package does not import rclpy; its modules do.
"""
