# The sequential CLF-CBF-QP controller (companion/control). Every key is required; unknown keys are errors.
# Values: math.md's starting values, which fly scenarios (a), (b), (c) of config/scenarios/.

# Nominal model used by the controller (the vehicle's true parameters may differ).
model:
  mass_kg: 1.0            # m, (0, inf)
  inertia_kg_m2: 0.25     # J, (0, inf)
  max_thrust_n: 40.0      # F_max, (0, inf)
  max_moment_nm: 20.0     # M_max, (0, inf)
  gravity_m_s2: 9.81      # g, (0, inf)

# Position level: V = 1/2 m|e_v|^2 + 1/2 k1|e_x|^2 + eps1 e_x.e_v; condition dV/dt + eta1 V <= 0.
# Rules: eps1^2 < m k1 (V positive definite), eta1 <= 2 eps1 / m (feasible where a = 0).
position:
  k1: 6.0                 # N/m, (0, inf)
  eps1: 2.0               # N s/m, (0, inf)
  eta1: 2.0               # 1/s, (0, inf)
  q_diag: [1.0, 1.0]      # Q = diag(q) in 1/2 f'Qf, each (0, inf)
  objective: feedforward  # feedforward: 1/2 (f - m a_d)'Q(f - m a_d) (tracks b, c to ~1 cm) | min_norm: 1/2 f'Qf (the paper)
  max_tilt_rad: 1.4       # tilt guard on theta_c, (0, pi/2)

# Orientation level: V_th = 1/2 J de^2 + 1/2 k2 e^2 + eps2 e de; QP weights lambda1 (thrust), lambda2 (slack).
# Rule: eps2^2 < J k2.
orientation:
  k2: 40.0                # N m/rad, (0, inf)
  eps2: 1.0               # N m s/rad, (0, inf)
  eta2: 4.0               # 1/s, (0, inf)
  lambda1: 1.0            # (0, inf)
  lambda2: 100.0          # (0, inf)
  theta_rate_c_source: filtered_difference   # d(theta_c)/dt: filtered_difference | analytic
  theta_rate_filter_tau_s: 0.02   # s, low-pass of the filtered_difference estimate, [0, 1]

# Barrier rows: h = gamma_h g_hat + d(g_hat)/dt; B = h^-a.
# reciprocal: A_F F + A_M M >= -C - (gamma_b / a) sign(h)|h|^(2a+1);  zeroing: >= -C - gamma_b h.
cbf:
  gamma_h: 2.0            # 1/s, (0, inf)
  a: 1.0                  # (0, 10]
  gamma_b: 1.0            # (0, inf)
  row_form: reciprocal    # reciprocal | zeroing
  robust_margin: 0.0      # units of ĥ̇ (ĥ per second), [0, 1e6]: added to every row's right-hand side, so the
                          # QP asks for ĥ̇ >= -alpha(ĥ) + margin on the estimate (room for estimation error and
                          # model mismatch); 0 = the paper's row. Optional (absent = 0). Effect: README/campaign

# Deadlock detection and escape (companion/control/escape.py, docs/deadlock.md). Changes only the reference of the
# position level (the CBF rows and their residual check are untouched). Optional: absent keys take these values.
# Stall: over window_s, the distance to the reference shrank by < min_progress_m, it is > min_distance_m, and a CBF
# row bound on >= half the steps, and the reference moved no faster than max_reference_speed_m_s. Escape: follow the boundary of the disks inflated to sqrt(beta b^2 + k1_sigma) +
# clearance_m, aiming lead_m ahead, in the sense with the shorter way round (not below ground + clearance_m),
# until the straight way to the reference is free (at least window_s, at most max_duration_s).
escape:
  enabled: true           # resolve stalls (false: detect and log them only)
  window_s: 1.0           # s, [0.05, 60]: stall window, and the shortest escape
  min_progress_m: 0.05    # m, [0, 10]: less progress than this over the window is a stall
  min_distance_m: 0.2     # m, [0, 100]: no stall is declared this close to the reference
  clearance_m: 0.4        # m, (0, 10]: distance kept outside the augmented safe disk while escaping
  lead_m: 1.0             # m, (0, 10]: how far ahead along the boundary the escape's reference point is
  max_duration_s: 30.0    # s, (0, 3600]: an escape that has not freed the way by then gives up
  max_reference_speed_m_s: 0.5   # m/s, [0, 100]: a faster reference comes out from behind an obstacle by itself

control:
  rate_hz: 250.0          # control rate, [10, 2000]

qp:
  backend: daqp           # daqp (exact dense active set; default: fastest to meet the residual bar) | osqp
  residual_tol: 1.0e-9    # every CBF row must hold to this on the input returned, (0, 1e-3]
  osqp:                   # used when backend = osqp
    eps_abs: 1.0e-12      # (0, 1e-3]
    eps_rel: 1.0e-12      # (0, 1e-3]
    max_iter: 20000       # [1, 1000000]
    polish: true
    polish_refine_iter: 10   # [0, 1000]
    rho: 0.1              # (0, inf)
    adaptive_rho: true
