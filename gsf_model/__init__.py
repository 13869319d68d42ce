"""gsf_model: the GSF network (paper "Scalable Primitives for Generalized Sensor Fusion").

Primitives: `space.CartesianSpace` (and the `space.Space` interface), `pose.Pose` (batched
SE(3)), `grid.Grid` ((N, C, Z, X, Y) + Space + Pose), `space_warp.space_warp` /
`space_warp.SpaceWarp`. Parts: `voxelize.Voxelizer` (numba hard voxelization),
`encoders.PointNetEncoder`, `backbone.HourglassBackbone`, `heads.AFDetHead`,
`heads.OccupancyHead`; `model.GSFModel` assembles them from a `config.load_config` file.
Training and inference: `train.train`, `predict.predict`, the `gsf-model` CLI (`cli.main`).
"""
