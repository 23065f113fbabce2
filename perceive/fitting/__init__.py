"""6-DoF pose and shape fitting (paper §7.1): PnP-RANSAC initialisation from dense 2D/3D
correspondences, then the joint minimisation of E = lc Ec + ls Es + lr Er, alternating rigid pose
steps and shape steps. Es goes through a sparse soft rasteriser written in torch."""
