"""Training the learned parts, whose checkpoints the agent loads: ``encoder`` (the DEBiT encoder's CroCo and
RPEV stages), ``mapper`` and ``pose`` (the depth-free mapper and the odometry-error estimator), ``pairs`` (the
view pools and pairs they learn from), ``scaling`` and ``predictors`` (compute curves and the baselines of
``eval rpev``), ``gradcheck`` (the convolution kernels checked against torch's own)."""
