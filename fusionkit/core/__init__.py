"""The core: records, frames, state, filters, configuration, graph and scheduler.

Nothing in here imports a plugin, a plotting library, ROS or rosbags.
"""
