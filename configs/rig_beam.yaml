# Former default (stiff short beam, kept for comparison): stiff lateral-tilt modes at 46-50 Hz, zeta ~0.45.
# spring in bending, spring root clamped in the handle. SI units throughout
# (kg, m, s, rad, N). Frames: base b (x forward, y left, z up when upright),
# camera c = the camera's centre of mass with OpenCV optical axes
# (x right, y down, z forward); see springgraph/rig.py.
name: beam_stiff
units: "SI: kg, m, s, rad, N"
mass: 0.15                      # kg
inertia: [2.5e-4, 2.5e-4, 2.5e-4] # kg m^2, diagonal about the COM, camera frame (isotropic: pose-only spring model exact)
gravity: 9.81                   # m/s^2
T_b_root:                       # spring reference = unloaded tip, in the base frame; the clamp (handle top)
  p: [0.0, 0.0, 0.08]           # is L = 0.08 m below it; spring axis = base +z
  R: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
T_c_tip:                        # spring tip in the camera frame: 0.10 m below the COM (camera +y is down);
  p: [0.0, 0.10, 0.0]           # tip axes = root axes at rest, i.e. R_c_tip = R_b_c^T
  R: [[0, -1, 0], [0, 0, -1], [1, 0, 0]]
spring:                         # clamped cantilever along the root's +z axis (K6 derived, see rig.beam_stiffness)
  model: beam
  length: 0.08                  # m, free length L (clamp to tip); rest deflection e0 = 0
  EI: [0.045, 0.054]           # N m^2, bending stiffness about the tip x and y axes (1.2x on y)
  axial: 100.0                  # N/m
  torsion: 0.045                # N m/rad
cubic: 0.0                      # 1/rad^2, rotational hardening (stiffness x (1 + cubic e^2))
beta: 0.003                     # s, damping C6 = beta K6 (light: about 2.5% of critical on the swing modes)
effects: {}                     # switched-on effects (simulator.EFFECTS), name: parameter
