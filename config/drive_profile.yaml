# ccpr_ros: the motor drive's object dictionary and PDO layout (CANopen CiA 301 / CiA 402).
# Heinzmann does not publish the object dictionary of its drives, so these are the standard
# CiA 402 objects. Check each one on the real drive before the first run (doc/hardware.md,
# "Check on the real drive before the first run").
# Set `eds` to the drive's EDS file to use its object dictionary instead (canopen reads EDS/DCF);
# the object indices below must still name the objects the driver uses. With an EDS, only the
# objects the chosen can.mode uses must be in it (the error lists what each mode lacks); the
# PDO counts are the EDS's.
eds: ''                                     # path of the drive's EDS/DCF; '' = the built-in standard objects
device_profile: 402                         # low 16 bits of 0x1000 device type must equal this
quick_stop_option: 6                        # 0x605A: 6 = slow down on the quick-stop ramp and STAY in Quick Stop Active (holds the carrier); null = leave the drive's value. A drive that refuses 6 keeps its own (logged with what it does)
objects:                                    # name: [index, subindex, type]
  device_type: [0x1000, 0, u32]
  error_register: [0x1001, 0, u8]
  heartbeat_consumer: [0x1016, 1, u32]      # (producer node id << 16) | time in ms
  heartbeat_producer: [0x1017, 0, u16]      # [ms]
  error_behaviour: [0x1029, 1, u8]          # communication error: 0 pre-operational, 1 no change, 2 stopped (optional)
  abort_connection_option: [0x6007, 0, i16] # reaction to a lost heartbeat: 0 none, 1 fault, 2 disable voltage, 3 quick stop
  controlword: [0x6040, 0, u16]
  statusword: [0x6041, 0, u16]
  quick_stop_option: [0x605A, 0, i16]
  modes_of_operation: [0x6060, 0, i8]
  modes_display: [0x6061, 0, i8]
  position_actual: [0x6064, 0, i32]         # [counts]
  velocity_actual: [0x606C, 0, i32]         # [velocity units]
  target_torque: [0x6071, 0, i16]           # [per mille of rated torque]
  max_torque: [0x6072, 0, u16]              # [per mille of rated torque]
  rated_torque: [0x6076, 0, u32]            # [mN m]
  torque_actual: [0x6077, 0, i16]           # [per mille of rated torque]
  target_position: [0x607A, 0, i32]         # [counts]
  target_velocity: [0x60FF, 0, i32]         # [velocity units]
  supported_modes: [0x6502, 0, u32]         # bit 7 CSP, bit 8 CSV, bit 9 CST
# One RPDO and one TPDO per drive and SYNC cycle (transmission type 1: every SYNC). Sizes are
# chosen so that 4 drives at 500 Hz on 1 Mbit/s stay below 50 % bus load with worst-case bit
# stuffing (busload.py): 4-byte RPDO + 8-byte TPDO in cst, 6 + 6 bytes in csv and csp.
# `tpdo` may also be a list of lists (TPDO1, TPDO2, ...), e.g. [[statusword, position_actual],
# [velocity_actual]]: with velocity_actual mapped, theta_dot is the drive's own 0x606C instead
# of positions over the measured SYNC-to-SYNC time (that costs bus load: lower the rate).
pdo:
  cst:
    rpdo: [controlword, target_torque]
    tpdo: [statusword, position_actual, torque_actual]
  csv:
    rpdo: [controlword, target_velocity]
    tpdo: [statusword, position_actual]
  csp:
    rpdo: [controlword, target_position]
    tpdo: [statusword, position_actual]
# Only the drive emulator (ccpr_drive_emulator, sim_can, tests) reads this section: its inner
# loops, since a real drive closes them itself.
emulator:
  velocity_gain: 2.0                        # [V s/rad] csv inner loop on the winch speed (plus back-EMF feedforward)
  position_gain: 600.0                      # [V/rad] csp inner loop, as control.kp
  position_damping: 10.0                    # [V s/rad] csp inner loop, as control.kd
  brake_gain: 2000.0                        # [V/rad] holding brake when not enabled, modelled as a stiff position loop
  brake_damping: 20.0                       # [V s/rad]
  quick_stop_damping: 20.0                  # [V s/rad] Quick Stop Active: brake the winch speed to zero, then hold
