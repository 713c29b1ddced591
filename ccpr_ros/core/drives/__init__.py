# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The CAN layer: CANopen / CiA 402 master for the four winch drives and a drive emulator.

ROS-free (python-can and canopen only). :mod:`.master` is the driver logic the ``can_driver``
node calls once per control cycle; :mod:`.emulator` is a CiA 402 slave whose motor, gear and
winch are the core actuator model, coupled to a core plant. Device units exist only in
:mod:`.units`.
"""
