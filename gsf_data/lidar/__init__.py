"""LiDAR processing on recorded scans: beams, azimuth columns, rings, detection maps, LD
simulation and statistics."""
