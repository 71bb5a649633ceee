"""OCPP chargers in the graph: the protocol mapping (mapping.py, no ROS), the central-system
endpoint (central.py), the gateway's EV nodes (gateway_node.py) and the charge-point simulator
(station_sim.py). docs/chargers.md."""
