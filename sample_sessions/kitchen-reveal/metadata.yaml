rosbag2_bagfile_information:
  version: 8
  storage_identifier: mcap
  duration:
    nanoseconds: 2200000000
  starting_time:
    nanoseconds_since_epoch: 1700000000000000000
  message_count: 269
  topics_with_message_count:
  - topic_metadata:
      name: /robot_description
      type: std_msgs/msg/String
      serialization_format: cdr
      offered_qos_profiles: "- history: 3\n  depth: 0\n  reliability: 1\n  durability:\
        \ 1\n  deadline: &id001\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\
        \ *id001\n  liveliness: 1\n  liveliness_lease_duration: *id001\n  avoid_ros_namespace_conventions:\
        \ false\n"
      type_description_hash: ''
    message_count: 1
  - topic_metadata:
      name: /tf_static
      type: tf2_msgs/msg/TFMessage
      serialization_format: cdr
      offered_qos_profiles: "- history: 3\n  depth: 0\n  reliability: 1\n  durability:\
        \ 1\n  deadline: &id001\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\
        \ *id001\n  liveliness: 1\n  liveliness_lease_duration: *id001\n  avoid_ros_namespace_conventions:\
        \ false\n"
      type_description_hash: ''
    message_count: 1
  - topic_metadata:
      name: /joint_states
      type: sensor_msgs/msg/JointState
      serialization_format: cdr
      offered_qos_profiles: "- history: 3\n  depth: 0\n  reliability: 1\n  durability:\
        \ 2\n  deadline: &id001\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\
        \ *id001\n  liveliness: 1\n  liveliness_lease_duration: *id001\n  avoid_ros_namespace_conventions:\
        \ false\n"
      type_description_hash: ''
    message_count: 221
  - topic_metadata:
      name: /camera/camera/depth/camera_info
      type: sensor_msgs/msg/CameraInfo
      serialization_format: cdr
      offered_qos_profiles: "- history: 3\n  depth: 0\n  reliability: 1\n  durability:\
        \ 2\n  deadline: &id001\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\
        \ *id001\n  liveliness: 1\n  liveliness_lease_duration: *id001\n  avoid_ros_namespace_conventions:\
        \ false\n"
      type_description_hash: ''
    message_count: 23
  - topic_metadata:
      name: /camera/camera/depth/image_rect_raw
      type: sensor_msgs/msg/Image
      serialization_format: cdr
      offered_qos_profiles: "- history: 3\n  depth: 0\n  reliability: 1\n  durability:\
        \ 2\n  deadline: &id001\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\
        \ *id001\n  liveliness: 1\n  liveliness_lease_duration: *id001\n  avoid_ros_namespace_conventions:\
        \ false\n"
      type_description_hash: ''
    message_count: 23
  compression_format: ''
  compression_mode: ''
  relative_file_paths:
  - kitchen-reveal_0.mcap
  files:
  - path: kitchen-reveal_0.mcap
    starting_time:
      nanoseconds_since_epoch: 1700000000000000000
    duration:
      nanoseconds: 2200000000
    message_count: 269
  custom_data:
    recorder: occlugrasp 0.1.0
  ros_distro: occlugrasp
