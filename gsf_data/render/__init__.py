"""Pictures of frames: a bird's-eye view and each camera with the LiDAR points and the boxes.

`styles` names what a box is (ground truth, prediction, and with an evaluation true and false
positives, misses and ignored boxes) and how each is drawn; `bev` and `camera_view` draw one
view with Pillow (no display, pixel-exact placement: a box at a known place colours known
pixels); `frame_render` lays a frame's views out with a legend, `animation` writes several
frames as a GIF, and `render_job` is `gsf-data render`. Projections go through
`gsf_data.visibility.camera_depth.CameraProjection.project_ego`, the one the visibility job
and the notebooks use.
"""
