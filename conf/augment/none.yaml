# No augmentation beyond paired crops and flips (ablation w/o MGAF).
name: none
transform: null
figure_samples: 0
