# Table III / Fig. 10: paper-fast-rdpg.yaml retrained with the paper's other reward,
# free-space reward r_free = 1.5 and no step penalty (r_step = 0.0; the paper's run uses
# 0.1 / -0.6), everything else unchanged.
base: ../paper-fast-rdpg.yaml
env: {r_free: 1.5, r_step: 0.0}
