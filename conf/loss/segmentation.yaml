# MGAF foreground segmenter: bce * BCEWithLogits + dice * (1 - Dice)  (src/models/losses.py)
_target_: src.models.losses.SegmentationLoss
bce: 1.0
dice: 1.0
