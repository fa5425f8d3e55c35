"""The Cartesian task's arithmetic (the seed's Section II task, a PD on the pose): the pose errors
and the acceleration the task asks. The references of the compiled kernels (_arm_model's
task_errors and task_acceleration; test_task holds them equal); the controller's task stage
(SafetyController._task_acceleration) calls them through its kernels."""
from __future__ import annotations

import math

import numpy as np
import pinocchio as pin


def saturate(e: np.ndarray, limit: float, norm: float) -> np.ndarray:
    """e (of norm `norm`) scaled down to norm `limit`, its direction kept."""
    return e if norm <= limit else e * (limit / norm)


def task_errors(p_ref, R_ref, position, rotation, max_position_error_m: float,
                max_orientation_error_rad: float) -> tuple[np.ndarray, np.ndarray, float, float]:
    """(e_p, e_o, |e_p| [m], |e_o| [rad]): the position error p_ref − x and the orientation error
    log3(R_ref Rᵀ) (world frame), each saturated to its limit, and their norms before that."""
    e_p = p_ref - position
    e_o = pin.log3(R_ref @ rotation.T)
    n_p, n_o = math.sqrt(float(e_p @ e_p)), math.sqrt(float(e_o @ e_o))
    return saturate(e_p, max_position_error_m, n_p), saturate(e_o, max_orientation_error_rad, n_o), n_p, n_o


def task_acceleration(a_ref, v_ref, dw_ref, w_ref, jacobian, qd, e_p, e_o, kp: float, kd: float,
                      kp_o: float, kd_o: float, rate: float) -> np.ndarray:
    """The task acceleration [linear; angular] the PD asks of the task frame:
    r² a_ref + kd (r v_ref − J_v q̇) + kp e_p, and the same with the angular terms and gains; r is the
    reference's time-scaling rate (1: none), which scales its velocity by r and acceleration by r²."""
    twist = jacobian @ qd
    r2 = rate * rate
    return np.concatenate([r2 * a_ref + kd * (rate * v_ref - twist[:3]) + kp * e_p,
                           r2 * dw_ref + kd_o * (rate * w_ref - twist[3:]) + kp_o * e_o])
