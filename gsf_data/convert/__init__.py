"""Log conversion: MCAP, ROS 1 / ROS 2 bags, KITTI and nuScenes/Lyft tables into gsf datasets,
and gsf datasets back out to MCAP (`gsf-data convert`, `gsf-data export-mcap`)."""
