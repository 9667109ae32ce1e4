# The sequential CLF-CBF-QP controller (companion/control). Every key is required; unknown keys are errors.
# Values: math.md's starting values, which fly scenarios (a), (b), (c) of config/scenarios/.

# Nominal model used by the controller (the vehicle's true parameters may differ). `companion fly --airframe
# config/airframes/NAME.yaml` replaces this section with that airframe's; the gains below are per unit mass and
# inertia, so the same file fits every airframe (the CLF rules hold for any m, J once they hold per unit).
model:
  mass_kg: 1.0                       # [kg] (0.0, inf): m
  inertia_kg_m2: 0.25                # [kg m^2] (0.0, inf): J
  max_thrust_n: 40.0                 # [N] (0.0, inf): F_max
  max_moment_nm: 20.0                # [N m] (0.0, inf): M_max
  gravity_m_s2: 9.81                 # [m/s^2] (0.0, inf): g
  moment_arm_m: 0.0                  # [m] [0.0, 10.0]: |M| <= arm * min(F, F_max - F) as well (rotor thrust
                                     #   differences); 0: the box alone

# Position level: V = 1/2 m|e_v|^2 + 1/2 k1|e_x|^2 + eps1 e_x.e_v; condition dV/dt + eta1 V <= 0,
# with k1 = m k1_per_kg and eps1 = m eps1_per_kg (the bundled m = 1 kg: k1 = 6 N/m, eps1 = 2 N s/m).
# Rules: eps1_per_kg^2 < k1_per_kg (V positive definite), eta1 <= 2 eps1_per_kg (feasible where a = 0).
position:
  k1_per_kg: 6.0                     # [1/s^2] (0.0, inf): k1 = m k1_per_kg (omega1^2)
  eps1_per_kg: 2.0                   # [1/s] (0.0, inf): eps1 = m eps1_per_kg; eps1_per_kg^2 < k1_per_kg
  eta1: 2.0                          # [1/s] (0.0, inf): decay rate of V; eta1 <= 2 eps1 / m
  q_diag: [1.0, 1.0]                 # 2 numbers, each in (0.0, inf): Q = diag(q) in 1/2 f'Qf
  objective: feedforward             # min_norm | feedforward: feedforward: 1/2 (f - m a_d)'Q(f - m a_d) (tracks b, c
                                     #   to ~1 cm); min_norm: 1/2 f'Qf (the paper)
  max_tilt_rad: 1.4                  # [rad] (0.0, 1.5707963267948966): tilt guard on theta_c

# Orientation level: V_th = 1/2 J de^2 + 1/2 k2 e^2 + eps2 e de; QP cost 1/2 lambda1 (F-F_c)^2 + 1/2 M^2 + 1/2 lambda2 d^2,
# with k2 = J k2_per_kg_m2, eps2 = J eps2_per_kg_m2, lambda1 = lambda1_accel (J/m)^2 (the same cost in
# accelerations; the bundled J = 0.25 kg m^2: k2 = 40 N m/rad, eps2 = 1 N m s/rad, lambda1 = 1).
# Rule: eps2_per_kg_m2^2 < k2_per_kg_m2.
orientation:
  k2_per_kg_m2: 160.0                # [1/s^2] (0.0, inf): k2 = J k2_per_kg_m2 (omega2^2)
  eps2_per_kg_m2: 4.0                # [1/s] (0.0, inf): eps2 = J eps2_per_kg_m2; eps2_per_kg_m2^2 < k2_per_kg_m2
  eta2: 4.0                          # [1/s] (0.0, inf): decay rate of V_th
  lambda1_accel: 16.0                # (0.0, inf): QP weight of the thrust in accelerations: lambda1 = lambda1_accel
                                     #   (J/m)^2
  lambda2: 100.0                     # (0.0, inf): QP weight of the slack
  theta_rate_c_source: filtered_difference  # filtered_difference | analytic: d(theta_c)/dt
  theta_rate_filter_tau_s: 0.02      # [s] [0.0, 1.0]: low-pass of the filtered_difference estimate

# Barrier rows: h = gamma_h g_hat + d(g_hat)/dt; B = h^-a.
# reciprocal: A_F F + A_M M >= -C - (gamma_b / a) sign(h)|h|^(2a+1);  zeroing: >= -C - gamma_b h.
cbf:
  gamma_h: 2.0                       # [1/s] (0.0, inf): h = gamma_h g_hat + d(g_hat)/dt
  a: 1.0                             # (0.0, 10.0]: B = h^-a
  gamma_b: 1.0                       # (0.0, inf): class-K gain of the barrier row
  row_form: reciprocal               # reciprocal | zeroing: the barrier row's right-hand side
  robust_margin: 0.0                 # [h/s] [0.0, 1000000.0]: added to every row's right-hand side: the QP asks for
                                     #   dh/dt >= -alpha(h) + margin on the estimate; 0 = the paper's row (optional)
  position_barrier: true             # true | false: filter the position level's force with the plain barrier where
                                     #   only thrust away from an obstacle can hold it (math.md); false = the paper's
                                     #   position level (optional)

# Deadlock detection and escape (companion/control/escape.py, docs/deadlock.md). Changes only the reference of the
# position level (the CBF rows and their residual check are untouched). Optional: absent keys take these values.
# Stall: over window_s, the distance to the reference shrank by < min_progress_m, it is > min_distance_m, and a CBF
# row bound on >= half the steps, and the reference moved no faster than max_reference_speed_m_s. Escape: follow the boundary of the disks inflated to sqrt(beta b^2 + k1_sigma) +
# clearance_m, aiming lead_m ahead, in the sense with the shorter way round (not below ground + clearance_m),
# until the straight way to the reference is free (at least window_s, at most max_duration_s).
escape:
  enabled: true                      # true | false: resolve a stall (detection runs and is logged either way)
  window_s: 1.0                      # [s] [0.05, 60.0]: stall window, and the shortest escape
  min_progress_m: 0.05               # [m] [0.0, 10.0]: less progress towards the reference than this over the window:
                                     #   no progress
  min_distance_m: 0.2                # [m] [0.0, 100.0]: no stall is declared this close to the reference
  clearance_m: 0.4                   # [m] (0.0, 10.0]: the escape keeps this far outside every augmented safe disk
  lead_m: 1.0                        # [m] (0.0, 10.0]: carrot distance ahead along the boundary
  max_duration_s: 30.0               # [s] (0.0, 3600.0]: an escape longer than this gives up (the detector re-arms)
  max_reference_speed_m_s: 0.5       # [m/s] [0.0, 100.0]: no stall is declared while the reference moves faster than
                                     #   this

control:
  rate_hz: 250.0                     # [Hz] [10.0, 2000.0]: control rate of companion simulate; companion fly runs at
                                     #   the companion file's

qp:
  backend: daqp                      # daqp | osqp: daqp: exact dense active set (default: fastest to meet the
                                     #   residual bar) | osqp
  residual_tol: 1.0e-9               # (0.0, 0.001]: every CBF row must hold to this on the input returned
  osqp:                   # used when backend = osqp
    eps_abs: 1.0e-12                 # (0.0, 0.001]: absolute tolerance
    eps_rel: 1.0e-12                 # (0.0, 0.001]: relative tolerance
    max_iter: 20000                  # [1, 1000000]: iteration limit
    polish: true                     # true | false: polish the solution
    polish_refine_iter: 10           # [0, 1000]: refinement iterations of the polish
    rho: 0.1                         # (0.0, inf): ADMM step
    adaptive_rho: true               # true | false: adapt rho
