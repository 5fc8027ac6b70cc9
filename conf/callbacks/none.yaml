# No callbacks (no checkpoints either): for quick debugging only.
