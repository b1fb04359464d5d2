"""Rosbag2 recording, reading, replay and offline fear learning, on the pure-Python ``rosbags`` library.

Modules
    ``storage``   :class:`BagWriter`: a rosbag2 bag (MCAP or sqlite3) written message by message, split
                  into several storage files on request, with the publication sequence numbers the
                  recorder saw kept in ``metadata.yaml`` (``custom_data``) so records can be re-paired
    ``recovery``  :func:`recover_bag` (``fear-ros bag-recover``): a bag whose recording was cut short
                  (SIGKILL) rebuilt from its complete MCAP chunks or committed sqlite3 rows, sequence
                  numbers kept; :func:`bag_condition` tells the readers what state a bag is in
    ``adapters``  serialized CDR bytes -> numpy for observations (the numeric MultiArrays, Image,
                  LaserScan, Odometry, or a real-time ``state_topics`` part) and catastrophe flags
                  (Bool), all through ``msg_adapters``
    ``records``   :class:`BagInput` (which topics mean what) and :func:`read_episodes`: a bag back into
                  the env's records, exactly paired (sequence numbers or per-topic order) for
                  fear_ros recordings, by timestamps for other robot stacks
    ``metrics``   ROC AUC, accuracy, reliability bins, Brier score and ECE, in numpy
    ``offline``   :func:`train_fear_from_bags`: D_D / D_S rebuilt with the online labelling, a split by
                  whole episodes, training, held-out metrics, a fear.pt that fear_node starts from
    ``replay``    score a bag's states with a fear.pt: danger.csv and danger.png
    ``plots``     danger score over a recorded trajectory and the reliability diagram
    ``synthetic`` records of a gymnasium env under a scripted policy, written as a recorder would

Nothing here creates a ROS node; the message classes and ``rclpy.serialization`` are used only to
decode and encode CDR bytes, so the same ``msg_adapters`` validate bag data and live data.
"""
