# recorder_node settings. `ieds launch --record NAME` sets bag_path (bags/NAME) and custom_data.
/recorder_node:
  ros__parameters:
    bag_path: ""                   # rosbag2 directory to create (required)
    storage: mcap                  # mcap | sqlite3
    flush_interval_s: 1.0          # data on disk at least this often
    queue_depth: 1000              # per subscription (reader side); > recorder_window_periods
    ready_timeout_s: 30.0          # wait for a publisher on every contract topic
    drain_s: 0.3                   # on SIGINT/SIGTERM: take what arrived, then close
    diagnostics_period_s: 1.0
    progress_period_s: 0.0         # progress at most this often (ieds launch: 0 lockstep, 0.05 rt)
    take_interval_s: 0.002         # let messages gather this long between wake-ups
