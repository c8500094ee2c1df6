# Spring-model (DFN) training: springgraph train REC_DIR ... --out model.pt --config configs/train.yaml
# Units: s, Hz, m/s^2, rad/s^2. Every key: springgraph.training.config (TrainConfig).
target_frame: camera        # camera: [f_c; alpha_c] (seed normalisation); world: [a_w - g_w; alpha_w] (direct, ablation)
model:
  hidden: 128               # MLP width
  depth: 3                  # hidden layers
  activation: silu          # smooth (the estimator differentiates N(D)): silu | tanh | gelu | softplus
  inputs: D+rate            # D: N(D) (9 features); D+rate: N(D, xi_D), xi_D = vee(D^-1 dD/dt) [rad/s; m/s] (viscous spring; code default D)
dataset:
  knot_spacing_s: 0.03      # spline knot spacing: must resolve the rig's fastest modes (the coil rig's ~9 Hz lateral tilt)
  sample_rate_hz: 120       # samples per second taken from the splines (every 3rd 360 Hz stamp)
  trim_s: 0.25              # dropped at both ends of each recording
  fit_max_nfev: 3           # Gauss-Newton evaluations of each spline fit
split:
  mode: blocks              # blocks: contiguous time blocks of every recording; recording: whole recordings
  block_s: 4.0
  val_fraction: 0.15
  test_fraction: 0.15
  guard_s: 0.15             # samples this close to a train/val/test boundary are dropped
optim:
  batch_size: 512
  lr: 0.002
  min_lr: 2.0e-5
  max_epochs: 300
  patience: 25              # early stopping on the validation loss (epochs)
  lr_patience: 6            # plateau learning-rate decay (x0.5)
  lr_factor: 0.5
  max_time_s: 420           # training-loop wall-clock budget
  threads: 1                # torch intra-op threads of the training loop
  dtype: float32            # weights; load_model(..., dtype=torch.float64) for the estimator
  loss: mse
