# The comparisons' decode (src.eval, the main job's test): one rule for every method, network
# and classic alike. Points as in the paper (eq. 16-17): B >= 1.5 grey levels, a pixel with a
# clipped frame kept when its modulation passes; the Gray-code reliability below applies to all.
_target_: src.structured_light.decode_options.DecodeOptions
min_modulation: 1.5        # validity: modulation B >= this, grey levels of full_scale (paper: 1.5)
full_scale: 255.0          # grey levels the thresholds are written in (255: 8-bit levels, any file depth)
saturation_level: null     # fraction of full scale counted as clipped; null: one code below full scale (254/255, 65534/65535)
saturated: keep            # clipped pixels: drop (no point) | keep (point if B passes) | fit (unclipped frames, >= 3)
threshold: auto            # Gray threshold: auto | inverse | white_black | background
complementary: true        # correct the period edges with the complementary image when the capture has one
min_gray_contrast: 2.0     # grey levels: a Gray bit whose pattern and inverse differ less is unreliable; 0 = off
order_repair: true         # unreliable pixels take their fringe order from reliable neighbours (else dropped)
