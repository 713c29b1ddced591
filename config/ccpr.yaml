# ccpr_ros: the one source of truth for the rig (geometry, carrier, motors, gears, ropes, limits,
# gains, rates). Every node reads it through the `/**` wildcard; the headless scenario runner reads
# the same file. SI units, angles in rad (REP-103).
#
# The paper (Filipovic et al., CCPR / ARRO) gives almost no numbers. Every value below that the
# paper does not state is marked "assumed" with the reason; doc/model.md ("Assumptions") says
# how each one was chosen and what it changes.
#
# Frame `world`: right-handed, z up, origin at the anchor of rope k (motor 4, paper eq. 17). The
# four anchors lie in the plane z = 0 at the top corners of the box; the carrier hangs below.
# Winch angle convention: theta_i = l_i / R (rope length paid out over the drum radius), so
# +theta pays rope out and theta = 0 would be a rope wound up to its anchor.
/**:
  ros__parameters:
    joints: [winch_1, winch_2, winch_3, winch_4]   # fixes the order of every per-winch array
    cables: [cable_1, cable_2, cable_3, cable_4]   # rope i is wound by winch i
    world_frame: world                             # fixed frame of every position (REP-103)

    geometry:
      # assumed: 3.0 x 1.2 x 1.2 m; the paper's start and end points are symmetric about the
      # centre (1.5, 0.6, -0.6) of such a box with its top face at z = 0.
      box: [3.0, 1.2, 1.2]                  # [m] extent in x, y and depth below the anchors
      anchors:
        # assumed corner assignment: rope k (winch 4) at the origin is from the paper (eqs. 13,
        # 17); winches 1-3 were placed so that winch 1 has the fastest rope on the paper's path
        # (the paper's saturating motor).
        winch_1: [3.0, 0.0, 0.0]            # [m]
        winch_2: [3.0, 1.2, 0.0]            # [m]
        winch_3: [0.0, 1.2, 0.0]            # [m]
        winch_4: [0.0, 0.0, 0.0]            # [m]

    workspace:
      margin: 0.05                          # [m] keep-out band inside the box walls and below z = 0 (assumed)
      anchor_clearance: 0.20                # [m] minimum carrier distance to any anchor (assumed)

    winch:
      radius: 0.05                          # [m] drum radius R (assumed: 18 N m HFUC-14 peak / R ~ 360 N > 260 N wind)
      inertia: 1.0e-3                       # [kg m^2] drum inertia J_w (assumed: aluminium drum, 0.05 m)
      friction: 0.0                         # [N m s/rad] drum viscous friction b_w (assumed negligible)

    gear:
      harmonic_drive_ratio: 50.0            # HFUC-14-50: ratio 50 (from the paper's part number)
      belt_ratio: 1.0                       # assumed: the paper names a belt but not its ratio

    carrier:
      mass: 5.0                             # [kg] camera, gimbal and frame (assumed)

    gravity: 9.81                           # [m/s^2] a_cc of eq. 6 is read as gravity, +z

    motor:
      # Heinzmann SL100F: no datasheet found. Values are assumed for a ~200 W brushed DC motor
      # (no-load speed 400 rad/s and stall torque 2.9 N m at 24 V).
      armature_resistance: 0.5              # [ohm] R_a (assumed)
      torque_constant: 0.06                 # [N m/A] k_t (assumed)
      back_emf_constant: 0.06               # [V s/rad] k_e (assumed, = k_t in SI)
      rotor_inertia: 1.5e-4                 # [kg m^2] J_m incl. wave generator and pulley (assumed)
      viscous_friction: 1.0e-4              # [N m s/rad] b_m (assumed)
      # Chosen so that the paper model reproduces the paper's Fig. 8: winch 1 (the fastest rope
      # on the path, it needs about 24 V at cruise) saturates from 0.37 s into the move until
      # the deceleration, and winches 2-4 (at most about 18 V) never do. Measured on the paper
      # scenario: 24 V saturates 15 % of the time with 3.8 mm error, 22.0 V gives 28 mm error,
      # 21 V 51 mm, 12 V saturates three motors. 22.5 V keeps the error at 17 mm (RMS 6 mm).
      voltage_limit: 22.5                   # [V] U_max, |u_i| <= U_max (chosen, see above)
      current_limit: 0.0                    # [A] drive current limit; 0 disables it (the paper has none)

    rope:
      # Elastic rope model only (the paper's ropes are rigid; elastic ropes are its future work).
      axial_stiffness: 1.0e+5               # [N] EA; stiffness of a rope of free length L is EA/L (assumed: 2.5 mm Dyneema, conservative)
      axial_damping: 50.0                   # [N s] damping per unit strain rate; c = axial_damping/L (assumed, about 2 % of critical)
      tension_min: 5.0                      # [N] least tension a rope must keep to stay taut (assumed)
      tension_max: 360.0                    # [N] most tension: 18 N m repeated peak of HFUC-14 over R (assumed)

    limits:
      # The rig's hard limits of motion: the live trajectory.* limits may change only within them.
      max_speed: 0.5                        # [m/s] assumed: winch 1 saturates at about 0.42 m/s on the paper's path at U_max; faster plans cannot be tracked
      max_acceleration: 2.5                 # [m/s^2] assumed: well below g (ropes only pull: a downward acceleration near g slackens them all)

    safety:
      # The safety supervisor: the last stage before the motors in sim_plant, sim_can and
      # can_driver. Any breach stops the carrier (a controlled stop at braking_deceleration,
      # then hold), latches, and clears only by ~/reset_faults. See doc/safety.md.
      envelope_margin: 0.02                 # [m] envelope = the box shrunk by this (less than workspace.margin: goals never lie on it)
      min_depth: 0.03                       # [m] least carrier depth below the anchor plane (less than workspace.margin)
      anchor_clearance: 0.10                # [m] least carrier distance to any anchor (less than workspace.anchor_clearance)
      keep_out: []                          # [m] keep-out boxes, 6 numbers each: [x_min, y_min, z_min, x_max, y_max, z_max, ...]
      braking_deceleration: 2.5             # [m/s^2] deceleration of the controlled stop and of the braking-distance check (>= limits.max_acceleration)
      braking_jerk: 25.0                    # [m/s^3] the stop reaches and leaves its deceleration in 0.1 s (a step in deceleration sets the elastic carrier bouncing; assumed)
      max_speed: 0.75                       # [m/s] carrier speed limit (1.5 x limits.max_speed); the elastic paper move peaks at 0.53 m/s
      slack_timeout: 1.0                    # [s] a rope slack this long trips; the elastic paper move has one of 0.86 s (rope 4 while winch 1 saturates)
      max_disturbance: 10.0                 # [N] most force the disturbance topic may add, and what every plan must hold on top of its own (the paper's wind is disturbance.wind): the ropes hold 10 N in every direction at rest over 92 % of the goal workspace (30 N: 34 %, and the planner then refused 70 % of goals)
      enable_ramp: 0.3                      # [s] after ~/enable or ~/reset_faults the command blends from the supervisor's hold to the controller's over this (spreads the settling onto the controller's reference: 3-4 mm with elastic ropes)

    presets:
      # Named carrier goals for `ccpr_goto --preset NAME` [m], each inside the goal workspace.
      paper_start: [1.8, 0.3, -0.3]           # the paper's start point (section III)
      paper_end: [1.2, 0.9, -0.9]             # the paper's end point
      centre: [1.5, 0.6, -0.6]                # the middle of the box

    trajectory:
      # Path speed: assumed below the paper's 0.417 m/s (which config/scenarios/paper.yaml
      # sets). The shipped motor turns a winch at most U_max / L = 7.4 rad/s (eq. 3 unloaded), a
      # rope speed of 0.37 m/s, so at 0.417 m/s winches saturate and, with elastic ropes, 30 of
      # 40 random moves left a rope slack for over 1 s (up to 4.7 s). At 0.3 m/s the longest
      # slack over the same moves is 0.14 s, and no two ropes are ever slack at once.
      max_speed: 0.3                        # [m/s] (assumed, see above)
      max_acceleration: 1.668               # [m/s^2] assumed: reaches 0.417 m/s in 0.25 s (move lasts 2.74 s)
      max_jerk: 0.0                         # [m/s^3] 0 = unlimited (trapezoidal, as the paper)
      # Teleop jerk and planning floor, MEASURED together (elastic model, 5 kg, no wind): a
      # stick step with unlimited jerk steps the acceleration, which rings the elastic ropes and
      # dips a rope up to 12 N below its quasi-static tension. 1,000 stick episodes
      # (scripts/bench_fences.py): jerk 0 with a 10 N floor, 113 rope samples below t_min
      # (least 0 N); jerk 20 with 5 N: 0 (least 5.2 N); with 3 N: 133 (10,000 with a keep-out
      # box: 11 in the half that had 89, least 4.74 N: doc/motion.md). The floor costs goals:
      # of 300 random goals it refuses 11 % at 0 N, 26 % at 5 N, 41 % at 10 N.
      teleop_jerk: 20.0                     # [m/s^3] jerk limit of cmd_vel teleoperation (0 = unlimited)
      elastic_jerk: 20.0                    # [m/s^3] jerk limit of rope-checked goal and path plans with plant.model elastic (0 = max_jerk): the trapezoid's acceleration steps dip a rope up to 7.4 N below its quasi-static tension (PD lag and ringing; 59 samples below t_min in 1,000 goal sequences), 20 m/s^3 (MEASURED, scripts/bench_tension.py)
      goal_tolerance: 0.005                 # [m] distance at which a goal counts as reached
      tension_margin: 5.0                   # [N] planning floor: every plan keeps each rope this far above rope.tension_min (MEASURED: see above)
      # Every waypoint of a carrier_path is checked like a goal (workspace, static tensions:
      # about 0.3-0.4 ms each) before the path is taken, in the planning thread: 1,000 are checked
      # in about 0.4 s; at legs of twice path_blend (0.1 m) that is 100 m of path. 50,000 took
      # 10.8 s of checking and starved the reference loop (doc/motion.md, "Paths").
      max_path_waypoints: 1000              # most waypoints of a carrier_path; a longer one is refused, naming its count and this limit

    control:
      rate_hz: 500.0                        # [Hz] PD rate; what a 1 Mbit/s CAN bus carries for 4 drives
      command_interface: voltage            # u_i is a voltage [V] (paper eq. 20)
      # assumed gains (paper gives none), the same for every winch: closed-loop w_n ~ 100 rad/s.
      kp: [600.0, 600.0, 600.0, 600.0]      # [V/rad] K_lp of eq. 20
      kd: [10.0, 10.0, 10.0, 10.0]          # [V s/rad] K_lv of eq. 20
      feedforward: false                    # model feedforward (inertia, back-EMF, static load); off = the paper

    plant:
      model: elastic                        # paper | elastic (sim_plant default: the physically consistent one)
      step: 0.001                           # [s] fixed RK4 step, 2 per 2 ms control period: |lambda|max h = 0.2 (RK4 limit 2.8); halving it moves the paper run by 6e-11 m

    disturbance:
      # A force ON the carrier (both plant models, and the `disturbance` topic). The paper's
      # P_p = [200 sin(4 pi t) + 100 sin(8 pi t), 0, 0] N is added to the force the ropes must
      # supply (eq. 5: F = m (p_dd + a_cc) + P_p), so as a force on the carrier it is -P_p:
      # the axis -x below makes the paper model's runs the paper's.
      wind:
        enabled: false                      # the paper's wind is on in config/scenarios/paper.yaml
        amplitudes: [200.0, 100.0]          # [N] paper: 200 sin(4 pi t) + 100 sin(8 pi t)
        frequencies: [2.0, 4.0]             # [Hz]
        phases: [0.0, 0.0]                  # [rad]
        axis: [-1.0, 0.0, 0.0]              # force direction in world (normalised); paper: -P_p, x only
      csv: ''                               # optional time series t,fx,fy,fz [s, N]; '' = none; replaces the wind

    camera:
      # The camera on a pan-tilt head under the carrier (look-at: camera_target -> camera_head).
      frame: camera                         # TF frame of the camera, x forward (REP-103), child of camera_mount
      mount: [0.0, 0.0, -0.05, 0.0, 0.0, 0.0]   # [m, rad] head base in the carrier frame: x, y, z, roll, pitch, yaw (assumed: 5 cm below)
      pan_limits: [-3.1416, 3.1416]         # [rad] pan range (assumed: a full turn)
      tilt_limits: [-0.5236, 1.5708]        # [rad] tilt range, + looks down (assumed: 30 deg up to straight down)

# Per-node settings (not constants of the rig). `/**/<node>` matches the node in any namespace.
/**/trajectory_generator:
  ros__parameters:
    path_step: 0.05                         # [s] time between poses of planned_path
    replan_error: 0.05                      # [m] reference this far from a carrier that has stopped (dead loop): replan from the carrier; 0 = never
    state_timeout: 0.1                      # [s] no carrier_position this long: a stall; the plan pauses and resumes from the carrier
    arrival_timeout: 3.0                    # [s] after the plan ends, the carrier must be within goal_tolerance this soon or the goal failed
    cmd_vel_timeout: 0.25                   # [s] dead man: no cmd_vel this long brings the carrier to a smooth stop
    path_mode: once                         # carrier_path: once (to rest at the last waypoint) | loop | ping-pong
    path_blend: 0.05                        # [m] carrier_path blend radius (at most half the shorter leg)
    rope_check: true                        # every plan and stick step within what the ropes and motors of plant.model hold (time-scaled, or refused saying why); false: limits and fences only (ccpr_demo re-enacts the paper's experiment, wind and all)
    command_delay: 0.05                     # [s] use_sim_time only: a command takes effect at the tick of its stamp plus this (arrival plus this if unstamped), so a replay repeats its recording whatever the delivery; 0 = at arrival

/**/pd_controller:
  ros__parameters:
    setpoint_timeout: 0.1                   # [s] older winch_setpoint is stale: hold its position
    state_timeout: 0.1                      # [s] no joint_states this long: stop commanding, error
    wait_for_setpoint: auto                 # auto | always | never: answer joint_states(t) once winch_setpoint(t) is in (auto: under use_sim_time)
    setpoint_wait: 2.0                      # [s] wall time to wait for that setpoint before answering anyway (< sim_plant.lockstep_timeout; the plant waits without moving, so only a dead reference chain should reach it: 0.5 s was exceeded on a loaded 2-core host, desynchronising the graph)
    realtime_priority: 50                   # SCHED_FIFO priority of the node's threads (0 = normal; ros2_control asks for 50)

/**/sim_plant:
  ros__parameters:
    initial_position: [1.8, 0.3, -0.3]      # [m] start at rest in equilibrium (the paper's start point)
    command_timeout: 0.1                    # [s] no valid motor_commands this long: zero voltage, error
    real_time_factor: 1.0                   # simulated s per wall s; not 1 publishes /clock (use_sim_time elsewhere)
    lockstep: false                         # advance one control period per motor_commands, publish /clock
    lockstep_timeout: 5.0                   # [s] lockstep: wall time without commands = dead controller (> pd_controller.setpoint_wait; as can.lockstep_timeout); the plant does not move while it waits, so a long one only delays the detection and rides out a starved host (3 s: a controller stopped 2 s was taken for dead on a loaded 2-core host)
    publish_clock: false                    # publish /clock even at real time
    start_enabled: true                     # sim motors enabled at start (false: zero voltage until ~/enable)
    markers_rate_hz: 20.0                   # [Hz] markers publication rate
    tf_rate_hz: 50.0                        # [Hz] world -> carrier on /tf (0 = every 2 ms control period); carrier -> camera_mount once on /tf_static
    command_source: pd_controller           # the only node that may publish motor_commands (another one stops the rig)
    realtime_priority: 50                   # SCHED_FIFO priority of the node's threads (0 = normal)

/**/teleop_joy:
  ros__parameters:
    axes: [1.0, 0.0, 4.0]                   # Joy axes for x, y, z (-1 = none); a two-stick pad: left stick x/y, right stick up/down
    scale: [0.3, 0.3, 0.2]                  # [m/s] carrier speed at full stick per axis (the trajectory limits still apply)
    deadman_button: 4                       # hold this button to move (-1 = none; the dead man then is the stick alone)
    frame_id: world                         # frame of cmd_vel

/**/look_at:
  ros__parameters:
    rate_hz: 50.0                           # [Hz] camera_head and camera TF rate (a head servo takes 50 Hz)
