"""ROS 2 adapters shared by the nodes: topics, QoS, message conventions, parameters, main()."""
