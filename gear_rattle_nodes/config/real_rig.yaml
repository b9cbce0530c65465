# Launch config: the node suite on the REAL rig (embedded I/O controller over the GRIO UDP protocol).
#   ./rattle launch gear_rattle_nodes/config/real_rig.yaml --set pc_host=192.168.10.1 \
#       --set key_file=/etc/gear_rattle/grio.key [--set controller_host=192.168.10.2 ...]
# pc_host (the address of the PC's rig network interface: the bridge binds only it, never 0.0.0.0)
# and key_file (the GRIO key shared with the controller, an owner-only file: docs/protocol.md) have
# no default: the launcher refuses to start without them.
# Same nodes as the simulated rig; no sim_controller, no /clock: every node runs on the wall clock and
# the encoder bridge maps the controller's hardware stamps onto ROS time (stamp_source: synced).
launch:
  name: real_rig
  use_sim_time: false
  motor_stop_timeout_s: 1.0     # Ctrl-C: the servo process writes zero torque (motor disabled) first
  stop_timeout_s: 8.0
  safe_stop:                    # the launcher asks the controller here (from the bridge's address) to confirm the
                                #   motor stop after the servo exits, and stops the motor itself if it is not
    controller_host: ${controller_host}
    controller_port: ${controller_port}
    pc_host: ${pc_host}
    pc_port: ${pc_port}
    key_file: ${key_file}

variables:
  view_host: 127.0.0.1           # the Foxglove view's address and TCP port (view: below, ./rattle launch --view)
  view_port: 8765
  controller_host: 192.168.10.2   # the rig's I/O controller (a parameter: --set controller_host=...)
  controller_port: 17400
  pc_host: required              # the PC's rig network interface address (--set pc_host=...)
  pc_port: 17401
  key_file: required             # the GRIO key file shared with the controller, owner-only (--set key_file=...)
  rig_file: ${repo_root}/rigs/seed_rig.yaml
  watchdog_timeout_s: 0.005       # 5 control periods without a fresh sample while driving -> latched fault
  bag: bags/rig_${stamp}
  batch_size: 20                  # samples (commands) per EncoderSampleBatch (ServoCommandBatch) on /encoder/samples
                                  #   (/servo/commands): 50 + 50 messages per second instead of 1000 + 1000; observers
                                  #   get samples up to 20 ms later (at once on a servo state change). 1 = one
                                  #   EncoderSample / ServoCommand per sample on /encoder/sample, /servo/command
  realtime_priority: 80           # SCHED_FIFO priority of the servo loop thread (needs CAP_SYS_NICE or an rtprio limit;
                                  #   refused: a warning, normal scheduling); 0 = normal scheduling
  cpu_affinity: ""                # CPUs of the servo loop thread, e.g. "3" for a core kept free for it; "" = any
  baseline_s: 20.0                # the seed's protocol: 20 s unforced baseline, then 60 s of forcing
  ramp_s: 2.0
  forcing_s: 60.0

processes:
  - name: recorder
    module: gear_rattle_nodes.recorder
    args: [-o, "${bag}", --qos-depth, "20000", --topics, /encoder/sample, /servo/command, /encoder/samples,
           /servo/commands, /forcing/plan,
           /analysis/eccentricity, /analysis/measurement, /analysis/prediction, /encoder/status, /servo/status]
    ros_args: false
    critical: true
  - name: servo
    module: gear_rattle_nodes.servo_process
    nodes: [encoder_bridge, pd_servo]
    critical: true
    motor: true
  - name: forcing
    module: gear_rattle_nodes.forcing_generator
    nodes: [forcing_generator]
    critical: true
  - name: analyser
    module: gear_rattle_nodes.analyser
    critical: false
  - name: predictor
    module: gear_rattle_nodes.predictor
    critical: false

parameters:
  encoder_bridge:
    ros__parameters:
      driver: udp
      key_file: ${key_file}       # the GRIO key shared with the controller (owner-only file)
      controller_host: ${controller_host}
      controller_port: ${controller_port}
      local_host: ${pc_host}
      local_port: ${pc_port}
      counts_per_rev: 40000
      stamp_source: synced        # hardware stamp + min(receipt - hardware) over a sliding window
      frame_id: rig
      reliable_streams: false     # real time: best effort keep-last. A reliable Fast DDS writer can block (up to
                                  # max_blocking_time) when a reader falls behind: never on the 1 kHz loop
      stream_depth: 1000
      batch_size: ${batch_size}
  pd_servo:
    ros__parameters:
      rig_file: ${rig_file}
      watchdog_timeout_s: ${watchdog_timeout_s}
      reliable_streams: false
      stream_depth: 1000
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
  analyser:
    ros__parameters:
      rig_file: ${rig_file}
      reliable_streams: false
      stream_depth: 5000
      batch_size: ${batch_size}   # sizes its /encoder/samples history (it takes both forms)
  predictor:
    ros__parameters:
      rig_file: ${rig_file}

# The Foxglove view (gear_rattle_nodes.view, docs/view.md): the suite's topics and the derived sweep channels over
# the Foxglove WebSocket protocol. Off unless enabled here or with ./rattle launch CONFIG --view.
view:
  enabled: false
  host: ${view_host}            # loopback only; any other address prints a warning (anyone who reaches it sees the rig)
  port: ${view_port}            # TCP port
  allow_control: false          # read-only: no client publishing, services or parameters (true is refused)
  message_backlog: 1024         # messages buffered per client; a client that falls behind loses its oldest beyond
  sched_idle: true              # SCHED_IDLE: the view runs only on CPU time no normal task wants (real time: the loop first)
