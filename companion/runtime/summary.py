"""DIR/summary.json of ``companion fly``: the mission's figures (from the step log, i.e. the companion's
estimate; ground truth is the vehicle's), the loop's timing, and the counters of every part.

Split by subject so that each function reads in one go; :func:`flight_summary` merges them.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from companion.control.controller import StepStatus
from companion.estimation.ekf import EkfCounters
from companion.exit_codes import ExitCode
from companion.runtime.steplog import percentile, settle_time_s

if TYPE_CHECKING:
    from companion.runtime.flight import FlightRunner

SETTLE_RADIUS_M = 0.05


def flight_summary(r: "FlightRunner", code: ExitCode, message: str) -> dict:
    out = _mission(r)
    out.update(_session(r, code, message))
    out.update(_timing(r))
    out.update(_counters(r))
    return out


def _mission(r: "FlightRunner") -> dict:
    sl = r.steplog
    ids = sl.obstacle_ids
    dur = r.scenario.duration_s
    t = sl.column("t_s")
    sel = t <= dur + 1e-9
    ex, ey = sl.column("est_x_m")[sel], sl.column("est_y_m")[sel]
    rx, ry = sl.column("ref_x_m")[sel], sl.column("ref_y_m")[sel]
    err = ((ex - rx) ** 2 + (ey - ry) ** 2) ** 0.5
    F, M = sl.column("thrust_n")[sel], sl.column("moment_nm")[sel]
    status = [row[sl.columns.index("qp_status")] for row, s in zip(sl.rows, sel) if s]
    fallback = sl.column("fallback")[sel]
    clear = {i: sl.column(f"clearance_est_{i}_m")[sel] for i in ids}
    cmin_by = {i: float(v.min()) for i, v in clear.items() if v.size}
    cmin = min(cmin_by.values()) if cmin_by else None
    n = int(sel.sum())
    is_sp = getattr(r.reference, "is_setpoint", False)
    return {
        "scenario": r.scenario.name,
        "cbf": r.cbf_enabled,
        "steps": n,
        "min_clearance_m": cmin,
        "clearance_source": "estimate",
        "collided": bool(cmin is not None and cmin < 0.0),
        "infeasible_steps": int(sum(s == StepStatus.INFEASIBLE.value for s in status)),
        "unverified_steps": int(sum(s == StepStatus.UNVERIFIED.value for s in status)),
        "fallback_steps": int(fallback.sum()) if n else 0,
        "stall_events": r.ctrl.escape.stall_events, "stall_steps": r.ctrl.escape.stall_steps,
        # mission steps in which the position level's barrier changed f* (cbf.position_barrier; math.md)
        "position_barrier_steps": int(sl.column("position_barrier")[sel].sum()) if n else 0,
        "max_cbf_residual": float(sl.column("max_cbf_residual")[sel].max()) if n else 0.0,
        "final_error_m": float(err[-1]) if n else None,
        "settle_time_s": (settle_time_s(t[sel], err, SETTLE_RADIUS_M) if (is_sp and n) else None),
        "min_thrust_n": float(F.min()) if n else None,
        "max_thrust_n": float(F.max()) if n else None,
        "max_abs_moment_nm": float(abs(M).max()) if n else None,
        "min_clearance_by_obstacle_m": cmin_by,
        "min_h_by_obstacle": {i: float(sl.column(f"h_{i}")[sel].min()) for i in ids if sel.any()},
        "min_g_hat_by_obstacle": {i: float(sl.column(f"g_hat_{i}")[sel].min()) for i in ids if sel.any()},
        "min_clearance_after_mission_m": (
            min(float(sl.column(f"clearance_est_{i}_m")[~sel].min()) for i in ids) if ids and (~sel).any() else None
        ),
        "duration_s": float(t[sel][-1]) if n else 0.0,
        "max_abs_lateral_m": r.max_abs_lateral_m,
        "max_abs_roll_rad": r.max_abs_roll_rad,
    }


def _session(r: "FlightRunner", code: ExitCode, message: str) -> dict:
    return {
        "limits": {"max_thrust_n": r.model.max_thrust_n, "max_moment_nm": r.model.max_moment_nm},
        "exit_code": int(code),
        "exit_reason": message,
        # giving up: braking with the barrier on before the hold (PeriodLoop._give_up); None: no brake
        "brake": None if getattr(r, "_brake", None) is None else {
            "start_t_s": r._brake.start_s, "end_t_s": r._brake.end_s, "bound_s": r._brake.until_s - r._brake.start_s,
            "start_speed_m_s": r._brake.start_speed_m_s, "end_speed_m_s": r._brake.end_speed_m_s,
            "stopped": r._brake.stopped, "reason": r._brake.reason},
        "mission_start_time_boot_ms": r.mission_t0_ms,
        "took_over_armed_vehicle": r.took_over,
        "end_action": r.cfg.session.end_action,
        "park_point": None if r.park is None else
        {"x_m": r.park.x_m, "y_m": r.park.y_m, "clearance_m": r.park.clearance_m},
        "autopilot_profile": r.profile,
        "autopilot_params": dict(r.autopilot_params),
        "realtime": r.realtime_status,
        "startup_s": dict(r.stage_times_s),
    }


def _timing(r: "FlightRunner") -> dict:
    """The loop's timing: controller and estimator step times, latency, answers and what was skipped."""
    return {
        "step_time_us_median": percentile(r.ctrl_us, 0.5),
        "step_time_us_p99": percentile(r.ctrl_us, 0.99),
        "control_rate_hz": r.cfg.rate_hz,
        "setpoints_sent": r.setpoints_sent,
        "setpoint_gap_ms_max": r.max_setpoint_gap_ms,
        "setpoint_gap_max_at_t_s": (None if r.max_setpoint_gap_at_ms is None or r.mission_t0_ms is None
                                    else (r.max_setpoint_gap_at_ms - r.mission_t0_ms) / 1000.0),
        "latency_us_median": percentile(r.latencies_us, 0.5),
        "latency_us_p99": percentile(r.latencies_us, 0.99),
        "latency_us_max": max(r.latencies_us) if r.latencies_us else None,
        "latency_clock": "ATTITUDE datagram's kernel receive timestamp (SO_TIMESTAMPNS) -> setpoint sendto returned",
        "handler_latency_us_median": percentile(r.handler_latencies_us, 0.5),
        "handler_latency_us_p99": percentile(r.handler_latencies_us, 0.99),
        "ekf_step_us_median": percentile(r.ekf_us, 0.5),
        "ekf_step_us_p99": percentile(r.ekf_us, 0.99),
        "late_steps": r.late_steps,
        "skipped_stale_periods": r.skipped_stale,
        "skipped_stale_samples": r.skipped_samples,
        "estimator_catch_ups": r.catch_ups,
        "backlog_drains": r.backlog_drains,
        # the largest age of the newest ATTITUDE / LOCAL_POSITION_NED the watchdog measured (companion/runtime/watchdogs.py)
        "telemetry_max_age_s": {"attitude": round(r.watchdogs.attitude.max_age_s, 4),
                                "position": round(r.watchdogs.position.max_age_s, 4)},
        "reacquisitions_refused": r.reacquire_refused,
        "answer_interval_periods": {str(k): v for k, v in r.actuator.intervals.items()},
        "late_step_threshold_us": r.cfg.watchdog.late_step_fraction * r.cfg.period_s * 1e6,
        "watchdog_checks": r.watchdogs.checks,
        "latency_compensation": {
            "enabled": r.rtt is not None,
            "round_trip_s_median": r.rtt.round_trip_s if r.rtt else None,
            "round_trip_samples": r.rtt.samples if r.rtt else 0,
            "round_trip_rejected": r.rtt.rejected if r.rtt else 0,
            "max_compensated_periods": r.comp_periods_max,
            "timesync_sent": r.timesync_sent,
        },
    }


def _counters(r: "FlightRunner") -> dict:
    ekf_c = r.ekf.counters if r.ekf is not None else EkfCounters()  # None: the vehicle was never heard
    lc = r.link.counters
    hover = r.hover
    thrust = r.actuator.thrust
    return {
        "thrust_clipped_steps": r.thrust_clips,
        "thrust_map": {
            "scale_n_initial": hover.cfg.initial_scale_n if hover else thrust.scale_n,
            "scale_n_final": thrust.scale_n,
            "hover_thrust_initial": r.initial_hover_thrust,
            "hover_thrust_final": r.actuator.hover_thrust_of(thrust.scale_n),
            "curve_factor": thrust.curve_factor,
            "autopilot_params": dict(r.thrust_params),
            "estimated": hover is not None,
            "estimator_updates": hover.updates if hover else 0,
            "estimator_gated": hover.gated if hover else 0,
            "estimator_sigma_fraction": hover.sigma_fraction if hover else None,
        },
        "link": {**lc.as_dict(), "receive_buffer_bytes": getattr(r.link, "receive_buffer_bytes", None)},
        "estimator": {"gated_outliers": ekf_c.gated_position + ekf_c.gated_attitude, **ekf_c.as_dict()},
        "accuracy_margin": {"sigma_factor": r.margin.cfg.sigma_factor, "reports": r.margin.reports,  # px4
                            "max_margin_m": r.margin.max_margin_seen_m, "rejected": r.margin.rejected,
                            "ekf_status_reports": r.ekf_status_reports},  # ardupilot: EKF_STATUS_REPORT
        "obstacle_tracks": {
            str(k): {"samples": tr.samples, "gated": tr.gated, "reacquired": tr.reacquired,
                     "out_of_order": tr.out_of_order, "duplicates": tr.duplicates}
            for k, tr in r.trackers.items()
        },
        "rejected": lc.rejected_source + lc.rejected_invalid + lc.bad_frames + getattr(lc, "rejected_v1", 0),
        "gated_outliers": ekf_c.gated_position + ekf_c.gated_attitude,
    }
