"""Demonstration recording into LeRobotDatasets, and teacher-feature precomputation."""
