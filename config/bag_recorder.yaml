# bag_recorder: record topics into a rosbag2 with the rosbags library. Every parameter's default.
# bag_recorder --ros-args --params-file config/bag_recorder.yaml -p output:=my_bag
/**:
  ros__parameters:
    output: ''                  # bag folder; empty: rosbag2_YYYY_MM_DD-HH_MM_SS in the cwd
    storage: mcap               # mcap or sqlite3
    if_exists: error            # existing output: error (refuse) or suffix (add a timestamp)
    all_topics: false           # also record every other topic (not /rosout, /parameter_events)
    discovery_period: 0.5       # s between looks for the types of not yet seen topics
    queue_depth: 100            # subscription queue depth
    flush_interval: 1.0         # s between flushes to disk: what a SIGKILL or power cut can lose
    topics:                     # default: every topic of the contract
      - adaptation/status
      - adaptation/trajectory
      - arm/joint_trajectory
      - feedback/accepted
      - feedback/status
      - feedback/trajectory
      - imitation/status
      - imitation/std
      - imitation/trajectory
      - joint_states
      - learning/error
      - learning/status
      - reward/weights
      - scene/obstacles
      - sim/contacts
      - sim/execution
      - sim/set_joints
      - sim/status
      - task/context
      - task/request
