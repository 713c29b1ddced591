# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""ROS 2 bags in MCAP format, one module per job (as python-can's ``can/io/``).

* :mod:`~ccpr_ros.ros.bag.schema`: a message type's full ``ros2msg`` definition, its class;
* :mod:`~ccpr_ros.ros.bag.mcap_file`: the MCAP file, complete after every flush;
* :mod:`~ccpr_ros.ros.bag.rosbag2`: the rosbag2 folder (``metadata.yaml``, version 9);
* :mod:`~ccpr_ros.ros.bag.recorder`: the node that records the graph, and its command line
  (``python -m ccpr_ros.ros.bag.recorder FOLDER``);
* :mod:`~ccpr_ros.ros.bag.reader`: messages and topic counts from a bag, without ROS.

The run's time series built from a bag's messages is :mod:`ccpr_ros.core.studies.timeseries`,
beside the report that uses it. Nothing is imported here: ``python -m`` of the recorder must find
it not yet loaded.
"""
