"""camcal_ros benchmarks: accuracy, speed and throughput, each against a reference.

Every figure is a *ratio* against a reference measured in the same run, on the
same data: OpenCV on the same corners, mrcal on the same corners, or the
Cramér–Rao lower bound computed from the Jacobian at the ground truth.

Run ``python -m bench.run_all`` (``make bench``) for the full run that writes
``BENCHMARKS.md``; ``--quick`` for the CI-sized run; ``--only NAME`` for one.

Modules
-------
``accuracy``          synthetic Monte-Carlo error vs the CRLB and vs OpenCV / mrcal
``real_images``       OpenCV's left/right sample images: ours vs OpenCV vs mrcal vs Bouguet
``solver_speed``      calibration time vs number of views, ours vs ``cv2.calibrateCamera``
``detection_speed``   per-frame detection cost, ours vs plain ``findChessboardCorners``
``detection_recall``  recall and corner bias on hard renders, ours vs each OpenCV detector and their union
``node_throughput``   the ROS 2 node end to end over real DDS
``rig_accuracy``      camera rigs: relative pose vs the CRLB and ``cv2.stereoCalibrate``
``rig_peers``         camera rigs: our joint solve vs mrcal's on the same corners (rendered and real pair)
``honest_sigma``      real images: formal and cross-validated sigma vs the leave-one-out scatter
``tf_buffer_cost``    the TF buffer's CPU cost for a 6-joint arm at 500 Hz ``/tf``
``node_tf_load``      the running node's CPU with that ``/tf`` over DDS beside a 30 Hz camera
``drift_power``       the drift check: false alarms at its level, power against drift size, views needed
``fleet_throughput``  many recordings: serial vs Dask workers, memory per recording
``hand_eye``          hand-eye transform error vs arm noise, ours vs OpenCV's 5 hand-eye + 2 robot-world methods

This package deliberately imports nothing heavy here: ``run_all`` must set the
BLAS thread environment before numpy is first imported.
"""

#: Benchmark module names in the order ``run_all`` runs and the report shows them.
BENCHMARKS = (
    "accuracy",
    "real_images",
    "solver_speed",
    "detection_speed",
    "detection_recall",
    "node_throughput",
    "rig_accuracy",
    "rig_peers",
    "honest_sigma",
    "tf_buffer_cost",
    "node_tf_load",
    "drift_power",
    "fleet_throughput",
    "hand_eye",
)
