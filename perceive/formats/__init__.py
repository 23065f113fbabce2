"""File formats the product reads and writes: KITTI object labels and calib (:mod:`.kitti`), KITTI
tracking labels and odometry poses (:mod:`.kitti_tracking`), ApolloCar3D car poses (:mod:`.apollo`)."""
