"""Detections in the public benchmarks' own result formats (`gsf-eval export`).

`nuscenes_results` (a results JSON for nuscenes-devkit), `kitti_labels` (KITTI result files,
one per frame) and `av2_detections` (an AV2 detections feather) each read `inputs`: a run's
detections with the frames they belong to and the source names of those frames.
"""
