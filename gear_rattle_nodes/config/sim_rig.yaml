# Launch config: the node suite on the SIMULATED rig (sim_controller, lockstep, sim time).
#   ./rattle launch gear_rattle_nodes/config/sim_rig.yaml [--set NAME=VALUE ...]
# Blocks: launch (launcher settings), variables (${NAME} substitutions, overridable with --set;
# "auto_port" = a free UDP port), processes (one per OS process), parameters (a ROS parameter
# file: node_name: ros__parameters: ...; the launcher hands each process the sections of its nodes).
launch:
  name: sim_rig
  use_sim_time: true            # every node runs on /clock, published by the simulated rig
  motor_stop_timeout_s: 6.0     # Ctrl-C: the servo writes zero torque at once; this bounds its whole exit (a loaded
                                #   2-core machine once needed more than 2 s + 2 s to tear down rclpy)
  drain_s: 4.0                  # then the observers get this long to work through their queues
  stop_timeout_s: 8.0           # then the rest (the recorder closes its bag)
  safe_stop:                    # the launcher asks the rig controller here (from the bridge's address) to confirm the
                                #   motor stop after the servo exits, and stops the motor itself if it is not
    controller_host: 127.0.0.1
    controller_port: ${controller_port}
    pc_host: 127.0.0.1
    pc_port: ${bridge_port}
    key_file: ${key_file}

variables:
  view_host: 127.0.0.1           # the Foxglove view's address and TCP port (view: below, ./rattle launch --view)
  view_port: 8765
  rig_file: ${repo_root}/rigs/seed_rig.yaml
  controller_port: auto_port    # the simulated controller's UDP port
  bridge_port: auto_port        # the encoder bridge's UDP port (the rig PC side)
  key_file: auto_key_file       # the GRIO key shared by the simulated rig and the bridge: a fresh owner-only
                                #   file per launch, removed when the launcher exits
  clock_mode: lockstep          # lockstep (as fast as possible, deterministic) | realtime (1 kHz wall clock)
  clock_every: 100              # /clock every N control periods (100 ms of sim time; each publish costs the rig
                                #   ~1 ms and wakes every sim-time node: 20 took ~5 % of the lockstep step budget)
  stamp_source: hardware        # lockstep: ROS time of a sample = its hardware stamp = /clock
  watchdog_timeout_s: 1.0       # lockstep: wall-clock watchdog (the graph may pause); realtime: 0.005
  reliable_streams: true        # lockstep: reliable 1 kHz streams, nothing lost to the recorder
  batch_size: 50                # lockstep: 50 samples (commands) per EncoderSampleBatch (ServoCommandBatch) on
                                #   /encoder/samples (/servo/commands); 1 = one EncoderSample (ServoCommand) per
                                #   sample on /encoder/sample (/servo/command), as on the real rig
  flow_control_max_lag: 1000    # stream messages the recorder may be behind before the rig is held (batches
                                #   with batch_size > 1: 1000 = 25 s of sim time per stream at 50; use 2000 at 1)
  flow_control_topic: /recorder/status   # "" switches the lockstep back-pressure off
  realtime_priority: 0          # pd_servo: > 0 runs the servo loop thread SCHED_FIFO at this priority (needs
                                #   CAP_SYS_NICE; else a warning and normal scheduling); realtime on a shared machine: 80
  cpu_affinity: ""              # pd_servo: CPUs of the servo loop thread ("1", "2,3"); "" = any
  observer_nice: 5              # analyser and predictor run at this lower CPU priority: in lockstep the rig and
                                #   the servo loop (one ping-pong, the critical path) set the graph's speed
  seed: 0
  bag: bags/sim_${stamp}           # the recorder refuses an existing bag: one per launch
  baseline_s: 20.0
  ramp_s: 2.0
  forcing_s: 60.0

processes:
  - name: sim_rig
    module: gear_rattle_nodes.hardware.sim_controller
    args: [--rig, "${rig_file}", --listen, "127.0.0.1:${controller_port}", --peer, "127.0.0.1:${bridge_port}",
           --key-file, "${key_file}",
           --clock-mode, "${clock_mode}", --publish-clock, --clock-every, "${clock_every}", --seed, "${seed}"]
    ros_args: false
    critical: true
    last: true                  # stops after everything else
  - name: recorder
    module: gear_rattle_nodes.recorder
    args: [-o, "${bag}", --use-sim-time, --qos-depth, "20000", --topics, /encoder/sample, /servo/command,
           /encoder/samples, /servo/commands, /servo/setpoint, /forcing/plan, /analysis/eccentricity, /analysis/measurement, /analysis/prediction,
           /encoder/status, /servo/status]
    ros_args: false
    critical: true
  - name: servo
    module: gear_rattle_nodes.servo_process
    nodes: [encoder_bridge, pd_servo]
    critical: true
    motor: true                 # stopped first on Ctrl-C or a critical death
  - name: forcing
    module: gear_rattle_nodes.forcing_generator
    nodes: [forcing_generator]
    critical: true
  - name: analyser
    module: gear_rattle_nodes.analyser
    args: [--nice, "${observer_nice}"]
    critical: false
  - name: predictor
    module: gear_rattle_nodes.predictor
    args: [--nice, "${observer_nice}"]   # its model runs take seconds of CPU during the sweep
    critical: false

parameters:
  encoder_bridge:
    ros__parameters:
      use_sim_time: false       # stamps come from the controller's hardware clock (= /clock in lockstep);
                                # no /clock subscription waking the 1 kHz process
      driver: udp
      key_file: ${key_file}       # the GRIO key shared with the controller (owner-only file)
      controller_host: 127.0.0.1
      controller_port: ${controller_port}
      local_host: 127.0.0.1
      local_port: ${bridge_port}
      counts_per_rev: 40000
      stamp_source: ${stamp_source}
      frame_id: sim
      reliable_streams: ${reliable_streams}
      stream_depth: 20000       # [samples]; a batched stream keeps stream_depth / batch_size messages
      batch_size: ${batch_size}
  pd_servo:
    ros__parameters:
      use_sim_time: false       # see encoder_bridge
      rig_file: ${rig_file}
      watchdog_timeout_s: ${watchdog_timeout_s}
      reliable_streams: ${reliable_streams}
      stream_depth: 20000
      # lockstep: hold the rig while the recorder is more than flow_control_max_lag stream messages behind,
      # so that the bag is complete (a reader lagging more than its history would lose the oldest samples)
      flow_control_status_topic: ${flow_control_topic}
      flow_control_max_lag: ${flow_control_max_lag}
      batch_size: ${batch_size}
      realtime_priority: ${realtime_priority}
      cpu_affinity: "${cpu_affinity}"
  forcing_generator:
    ros__parameters:
      rig_file: ${rig_file}
      rotation_hz: 1.0
      baseline_s: ${baseline_s}
      ramp_s: ${ramp_s}
      forcing_s: ${forcing_s}
      spinup_s: 2.0
      rampdown_s: 2.0
      # lead of a plan's start over the generator's clock: in lockstep its clock is the last /clock
      # (every clock_every steps, 0.1 s) and sim time runs ~2-3x faster than the wall clock, so the
      # plan must reach the servo within (start_delay_s - 0.1 s) / 3 of wall time (pd_servo refuses
      # a plan first seen more than max_late_start_s after its start)
      start_delay_s: 1.0
      eps_values_rad: [0.39, 0.40, 0.41, 0.42, 0.43, 0.44, 0.45, 0.46]
      phase_values_rad: [0.0, 0.7854, 1.5708, 2.3562, 3.1416, 3.9270, 4.7124, 5.4978]
  analyser:
    ros__parameters:
      rig_file: ${rig_file}
      baseline_skip_s: 1.0
      reliable_streams: ${reliable_streams}
      stream_depth: 20000
      batch_size: ${batch_size}  # sizes its /encoder/samples history (it takes both forms)
  predictor:
    ros__parameters:
      rig_file: ${rig_file}
      n_steady_periods: 30

# The Foxglove view (gear_rattle_nodes.view, docs/view.md): the suite's topics and the derived sweep channels over
# the Foxglove WebSocket protocol. Off unless enabled here or with ./rattle launch CONFIG --view.
view:
  enabled: false
  host: ${view_host}            # loopback only; any other address prints a warning (anyone who reaches it sees the rig)
  port: ${view_port}            # TCP port
  allow_control: false          # read-only: no client publishing, services or parameters (true is refused)
  message_backlog: 1024         # messages buffered per client; a client that falls behind loses its oldest beyond
  sched_idle: false             # SCHED_IDLE: lockstep keeps both CPUs busy: an idle-class view would hardly run
