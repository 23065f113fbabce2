"""Tracking metrics (MOTA, IDF1, HOTA), scripted scenarios, the KITTI tracking benchmark, ego-motion error."""
