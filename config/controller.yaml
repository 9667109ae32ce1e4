# The sequential CLF-CBF-QP controller (companion/control). Every key is required; unknown keys are errors.
# Values: math.md's starting values, which fly scenarios (a), (b), (c) of config/scenarios/.

# Nominal model used by the controller (the vehicle's true parameters may differ). `companion fly --airframe
# config/airframes/NAME.yaml` replaces this section with that airframe's; the gains below are per unit mass and
# inertia, so the same file fits every airframe (the CLF rules hold for any m, J once they hold per unit).
model:
  mass_kg: 1.0            # m, (0, inf)
  inertia_kg_m2: 0.25     # J, (0, inf)
  max_thrust_n: 40.0      # F_max, (0, inf)
  max_moment_nm: 20.0     # M_max, (0, inf)
  gravity_m_s2: 9.81      # g, (0, inf)

# Position level: V = 1/2 m|e_v|^2 + 1/2 k1|e_x|^2 + eps1 e_x.e_v; condition dV/dt + eta1 V <= 0,
# with k1 = m k1_per_kg and eps1 = m eps1_per_kg (the bundled m = 1 kg: k1 = 6 N/m, eps1 = 2 N s/m).
# Rules: eps1_per_kg^2 < k1_per_kg (V positive definite), eta1 <= 2 eps1_per_kg (feasible where a = 0).
position:
  k1_per_kg: 6.0          # 1/s^2 (= omega1^2, omega1 = 2.45 rad/s), (0, inf)
  eps1_per_kg: 2.0        # 1/s, (0, inf)
  eta1: 2.0               # 1/s, (0, inf)
  q_diag: [1.0, 1.0]      # Q = diag(q) in 1/2 f'Qf, each (0, inf)
  objective: feedforward  # feedforward: 1/2 (f - m a_d)'Q(f - m a_d) (tracks b, c to ~1 cm) | min_norm: 1/2 f'Qf (the paper)
  max_tilt_rad: 1.4       # tilt guard on theta_c, (0, pi/2)

# Orientation level: V_th = 1/2 J de^2 + 1/2 k2 e^2 + eps2 e de; QP cost 1/2 lambda1 (F-F_c)^2 + 1/2 M^2 + 1/2 lambda2 d^2,
# with k2 = J k2_per_kg_m2, eps2 = J eps2_per_kg_m2, lambda1 = lambda1_accel (J/m)^2 (the same cost in
# accelerations; the bundled J = 0.25 kg m^2: k2 = 40 N m/rad, eps2 = 1 N m s/rad, lambda1 = 1).
# Rule: eps2_per_kg_m2^2 < k2_per_kg_m2.
orientation:
  k2_per_kg_m2: 160.0     # 1/s^2 (= omega2^2, omega2 = 12.6 rad/s), (0, inf)
  eps2_per_kg_m2: 4.0     # 1/s, (0, inf)
  eta2: 4.0               # 1/s, (0, inf)
  lambda1_accel: 16.0     # weight of (F-F_c)/m against M/J, (0, inf)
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
