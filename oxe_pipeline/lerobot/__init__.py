"""LeRobot datasets both ways: a standardized dataset or a mixture exported as a LeRobotDataset
v3.0 directory (``export``), for PyTorch trainers that read LeRobot's format.

The other way, a LeRobot dataset as a conversion source, lives below conversion
(``oxe_pipeline.io.lerobot_source``), so that ``oxe convert`` opens it where it opens any source.
"""
