"""6-DoF pose and shape fitting (paper §7.1): PnP-RANSAC initialisation from dense 2D/3D
correspondences, a robust Levenberg-Marquardt solve of pose and shape on Ec + Er + priors (preset
``lm``, the default), then (preset ``joint``) the minimisation of E = lc Ec + ls Es + lr Er,
alternating rigid pose steps and shape steps. Es goes through a sparse soft rasteriser written in
torch (docs/design.md#fitting)."""
