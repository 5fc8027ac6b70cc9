# Paper eq. 12: L = mse * MSE + ssim * (1 - SSIM) + grad * gradient-L1  (src/models/losses.py)
_target_: src.models.losses.FringeLoss
mse: 1.0
ssim: 1.0
grad: 1.0
npr_weight: 0.0      # extra weight on non-phase-region (saturated / dark) pixels: w = 1 + npr_weight * npr
window_size: 11
