"""Texture quality: PSNR/SSIM, the synthetic texture test set, ``permo eval texture``."""
