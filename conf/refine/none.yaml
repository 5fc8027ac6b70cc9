# No phase refinement: every pixel keeps the phase its frames decode to.
_target_: src.structured_light.phase_refine.PhaseRefineOptions
enabled: false
