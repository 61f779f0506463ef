rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data:
    edge.clock: 'core t_ns: CLOCK_MONOTONIC in the live daemon, simulated time on
      the bench'
    edge.config_sha256: 
      74fcd321dca674b122c3fb22dbe625b8335e9b0cec85d2659b54de1ae762d61e
  duration:
    nanoseconds: 24060000000
  files:
  - duration:
      nanoseconds: 24060000000
    message_count: 12488
    path: flight.mcap
    starting_time:
      nanoseconds_since_epoch: 4000000
  message_count: 12488
  relative_file_paths:
  - flight.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 4000000
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 1
    topic_metadata:
      name: /edge/config
      offered_qos_profiles: []
      serialization_format: cdr
      type: edge_msgs/msg/FlightConfig
      type_description_hash: 
        RIHS01_a4b20a4b227522948eef797af1423a354d83ec968a84f8e4d2cde8039fd0b9e0
  - message_count: 241
    topic_metadata:
      name: /edge/input/obstacles
      offered_qos_profiles: []
      serialization_format: cdr
      type: edge_msgs/msg/ObstacleScan
      type_description_hash: 
        RIHS01_de13f3cbacf686fb0a890f7b5d6874c555620e9089942e73648f5e622bbf7770
  - message_count: 242
    topic_metadata:
      name: /edge/input/baro/pressure
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/FluidPressure
      type_description_hash: 
        RIHS01_22dfb2b145a0bd5a31a1ac3882a1b32148b51d9b2f3bab250290d66f3595bc32
  - message_count: 242
    topic_metadata:
      name: /edge/input/baro/temperature
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/Temperature
      type_description_hash: 
        RIHS01_72514a14126ab9f8a9abec974c78e5610a367b59db5da355ff1fb982d5bad4b8
  - message_count: 1205
    topic_metadata:
      name: /edge/input/imu
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/Imu
      type_description_hash: 
        RIHS01_7d9a00ff131080897a5ec7e26e315954b8eae3353c3f995c55faf71574000b5b
  - message_count: 5
    topic_metadata:
      name: /edge/vehicle/mode
      offered_qos_profiles: []
      serialization_format: cdr
      type: edge_msgs/msg/ModeChange
      type_description_hash: 
        RIHS01_60472875c5443a348e786bc8b37202262bb7c5bfc0d072bda57f96f32f260bd9
  - message_count: 1205
    topic_metadata:
      name: /edge/input/attitude
      offered_qos_profiles: []
      serialization_format: cdr
      type: edge_msgs/msg/Attitude
      type_description_hash: 
        RIHS01_7cfa443b682058d9350d3fafd7a8d98e0e5b5141178e5d5600fd8a0650d29549
  - message_count: 1205
    topic_metadata:
      name: /edge/input/local_position
      offered_qos_profiles: []
      serialization_format: cdr
      type: nav_msgs/msg/Odometry
      type_description_hash: 
        RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0
  - message_count: 25
    topic_metadata:
      name: /edge/swarm/tx/timesync
      offered_qos_profiles: []
      serialization_format: cdr
      type: edge_msgs/msg/PeerTimeSync
      type_description_hash: 
        RIHS01_cf9eb703dab987202d6e2e2717ea707084cd01d111e80ad4977f220a23fe3f4f
  - message_count: 25
    topic_metadata:
      name: /edge/swarm/stats
      offered_qos_profiles: []
      serialization_format: cdr
      type: edge_msgs/msg/PeerLinkStats
      type_description_hash: 
        RIHS01_7098947c88f93e53b82ff42f69d8b470f2e87bf3135daf47a8ea9870cfb066cc
  - message_count: 1204
    topic_metadata:
      name: /edge/estimate/altitude
      offered_qos_profiles: []
      serialization_format: cdr
      type: edge_msgs/msg/AltitudeEstimate
      type_description_hash: 
        RIHS01_eaa72765640c71ccc8d81325c017ffc537c2b01200d9794cdb60f2bd41f3aa25
  - message_count: 1204
    topic_metadata:
      name: /edge/estimate/horizontal
      offered_qos_profiles: []
      serialization_format: cdr
      type: geometry_msgs/msg/PoseWithCovarianceStamped
      type_description_hash: 
        RIHS01_26432f9803e43727d3c8f668d1fdb3c630f548af631e2f4e31382371bfea3b6e
  - message_count: 1204
    topic_metadata:
      name: /edge/estimate/horizontal/ext
      offered_qos_profiles: []
      serialization_format: cdr
      type: edge_msgs/msg/HorizontalEstimateExt
      type_description_hash: 
        RIHS01_1638e39ef10f4665b2feaad75e4aa7a0398346ff30cd32c5e90f61e5c28a0879
  - message_count: 9
    topic_metadata:
      name: /edge/mission/state
      offered_qos_profiles: []
      serialization_format: cdr
      type: edge_msgs/msg/MissionState
      type_description_hash: 
        RIHS01_9e604db107a418ba6c03f6bc870c1516a7f057e14e0475a38ab703e52605a46c
  - message_count: 241
    topic_metadata:
      name: /edge/swarm/tx/state
      offered_qos_profiles: []
      serialization_format: cdr
      type: edge_msgs/msg/PeerVehicleState
      type_description_hash: 
        RIHS01_81c35830bb85c9df7f53680374981b04411c79ebdba7f3ce5a5cf244a44a65f9
  - message_count: 241
    topic_metadata:
      name: /bench/truth
      offered_qos_profiles: []
      serialization_format: cdr
      type: geometry_msgs/msg/PointStamped
      type_description_hash: 
        RIHS01_4c0296af86e01e562e9e0405d138a01537247580076c58ea38d7923ac1045897
  - message_count: 332
    topic_metadata:
      name: /edge/swarm/rx/state
      offered_qos_profiles: []
      serialization_format: cdr
      type: edge_msgs/msg/PeerVehicleState
      type_description_hash: 
        RIHS01_81c35830bb85c9df7f53680374981b04411c79ebdba7f3ce5a5cf244a44a65f9
  - message_count: 332
    topic_metadata:
      name: /edge/input/peer_state
      offered_qos_profiles: []
      serialization_format: cdr
      type: edge_msgs/msg/PeerState
      type_description_hash: 
        RIHS01_b9cb7c3159ba5640a18a56da870a18dbb6dbf4769360d6552cacbc7e63a5fdb5
  - message_count: 241
    topic_metadata:
      name: /edge/peers/tracks
      offered_qos_profiles: []
      serialization_format: cdr
      type: edge_msgs/msg/PeerTracks
      type_description_hash: 
        RIHS01_727ba32edaab7624cef28ebe36796ef8a55816c4a904cc9d2588cc38cc47018a
  - message_count: 241
    topic_metadata:
      name: /edge/peers/poses
      offered_qos_profiles: []
      serialization_format: cdr
      type: geometry_msgs/msg/PoseArray
      type_description_hash: 
        RIHS01_af0cc36d190e104d546d168d6b39df04fa4b4ccecf59cb4c9ed328d3d5004aa0
  - message_count: 241
    topic_metadata:
      name: /edge/input/gps
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/NavSatFix
      type_description_hash: 
        RIHS01_62223ab3fe210a15976021da7afddc9e200dc9ec75231c1b6a557fc598a65404
  - message_count: 241
    topic_metadata:
      name: /edge/input/gps/ext
      offered_qos_profiles: []
      serialization_format: cdr
      type: edge_msgs/msg/GpsFixExt
      type_description_hash: 
        RIHS01_e5a15e7b08ac8f0d2f4aaae22cbd253ecc0be585beb60ba57ffbbc1956fc9a56
  - message_count: 240
    topic_metadata:
      name: /edge/input/range
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/Range
      type_description_hash: 
        RIHS01_b42b62562e93cbfe9d42b82fe5994dfa3d63d7d5c90a317981703f7388adff3a
  - message_count: 240
    topic_metadata:
      name: /edge/input/range/ext
      offered_qos_profiles: []
      serialization_format: cdr
      type: edge_msgs/msg/RangeExt
      type_description_hash: 
        RIHS01_f7ee463e0608ef68b953ddbef29811dbfff2c72eb55748a6f813be11fecce511
  - message_count: 8
    topic_metadata:
      name: /edge/output/command
      offered_qos_profiles: []
      serialization_format: cdr
      type: edge_msgs/msg/CommandEvent
      type_description_hash: 
        RIHS01_b0e02bcb598ab2a492a83707184154ac1ec3a01f7a64e34aa7e80745a5c90214
  - message_count: 38
    topic_metadata:
      name: /edge/swarm/rx/timesync
      offered_qos_profiles: []
      serialization_format: cdr
      type: edge_msgs/msg/PeerTimeSync
      type_description_hash: 
        RIHS01_cf9eb703dab987202d6e2e2717ea707084cd01d111e80ad4977f220a23fe3f4f
  - message_count: 777
    topic_metadata:
      name: /edge/output/setpoint
      offered_qos_profiles: []
      serialization_format: cdr
      type: geometry_msgs/msg/TwistStamped
      type_description_hash: 
        RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64
  - message_count: 777
    topic_metadata:
      name: /edge/output/setpoint/ext
      offered_qos_profiles: []
      serialization_format: cdr
      type: edge_msgs/msg/SetpointExt
      type_description_hash: 
        RIHS01_b7b8db6784d1530e4808072521173db1012f4f892b8c8f9946f1ffe283f14caa
  - message_count: 281
    topic_metadata:
      name: /edge/safety/separation
      offered_qos_profiles: []
      serialization_format: cdr
      type: edge_msgs/msg/Separation
      type_description_hash: 
        RIHS01_fcae6d225a87fdab90a2e7b6b65ada9fb3e421fdd338f813675119ad7001f5d5
  version: 9
