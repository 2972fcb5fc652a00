# IEDS plant parameters, set "consistent": as "paper" but the base radii are computed from the
# gear geometry (rb = z mn / (2 cos beta) cos alpha_t, tan alpha_t = tan alpha_n / cos beta),
# so the radius ratios equal the tooth ratios (3.0, 2.833; overall 8.5 = Table 5's ig).
base: paper
name: consistent
stage1:
  rb_p_mm: null
  rb_g_mm: null
  stiffness_scale: 1.0   # pure ISO 6336-1 mean mesh stiffness (paper's fit is not inherited)
stage2:
  rb_p_mm: null
  rb_g_mm: null
  stiffness_scale: 1.0   # pure ISO 6336-1 mean mesh stiffness
