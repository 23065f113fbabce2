"""The PerMO dense network (paper §6): per-box instance mask, 19-way part segmentation, per-part UV
regression (eq. 1: classify the part, then regress UV with that part's regressor) and vehicle type
(docs/design.md#dense-network).

Raw network tensors (:mod:`perceive.network.outputs`) stay inside this package; callers receive the
decoded :class:`core.types.DenseCorrespondence` (:mod:`perceive.network.decode`), the split
DensePose makes between its chart predictor output and chart result. Torch is imported here only.
"""
