"""rosbag2-format MCAP bags of the graph: writing (writer, recorder), reading and checking (reader),
export, repair (recovery) and replay (player). See docs/bags.md."""
