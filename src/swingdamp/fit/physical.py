"""The planar pendulum model of DESIGN.md section 6 and its discretisation.

Continuous, x = [v, theta, theta_dot], input F = horizontal force on the vehicle (N)::

    v'      = -(c_air/m_Q) v + (m_p g/m_Q) theta + (c_theta/(l m_Q)) theta' + F/m_Q
    theta'' =  (c_air/(m_Q l)) v - ((m_Q+m_p) g/(m_Q l)) theta
               - (c_theta (m_Q+m_p)/(m_Q m_p l^2)) theta' - F/(m_Q l)

With PX4's hover-thrust scaling an acceleration setpoint a gives F ~ k (m_Q + m_p) a_f, where
a_f follows a with a first-order lag tau (the attitude loop) and k is an input gain (1 ideally).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from scipy.linalg import expm

from swingdamp.fit.model import LinearModel, ModelKind

G = 9.80665


@dataclass(frozen=True)
class Airframe:
    """What the white box assumes known about the vehicle (Honeybee defaults)."""

    mass_kg: float = 0.796  # m_Q
    max_thrust_n: float = 4 * 6.85  # collective thrust at a normalised setpoint of 1
    c_air: float = 0.12  # linear drag N/(m/s): quadratic body drag linearised near 1 m/s
    c_theta: float = 0.001  # cable damping N m s


@dataclass(frozen=True)
class PendulumParams:
    vehicle_mass_kg: float
    payload_mass_kg: float
    cable_length_m: float
    c_theta: float
    c_air: float
    input_gain: float = 1.0
    lag_s: float = 0.0

    @property
    def swing_frequency_hz(self) -> float:
        mq, mp, l = self.vehicle_mass_kg, self.payload_mass_kg, self.cable_length_m
        return math.sqrt(G * (mq + mp) / (mq * l)) / (2 * math.pi)


def continuous_matrices(p: PendulumParams) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of the continuous model; x = [v, theta, theta_dot], u = F (N)."""
    mq, mp, l, ct, ca = p.vehicle_mass_kg, p.payload_mass_kg, p.cable_length_m, p.c_theta, p.c_air
    A = np.array([
        [-ca / mq, mp * G / mq, ct / (l * mq)],
        [0.0, 0.0, 1.0],
        [ca / (mq * l), -(mq + mp) * G / (mq * l), -ct * (mq + mp) / (mq * mp * l * l)],
    ])
    B = np.array([[1.0 / mq], [0.0], [-1.0 / (mq * l)]])
    return A, B


def discrete_matrices(p: PendulumParams, ts: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Discrete model on x = [v, theta, theta_dot, a_f], input the acceleration setpoint a (m/s^2).

    The pendulum is driven by F = k (m_Q + m_p) a_f held over each step (zero-order hold);
    a_f_{k+1} = alpha a_f_k + (1 - alpha) a_k with alpha = exp(-ts/tau) (0 when tau = 0)."""
    Ac, Bc = continuous_matrices(p)
    gain = p.input_gain * (p.vehicle_mass_kg + p.payload_mass_kg)
    M = np.zeros((4, 4))
    M[:3, :3] = Ac
    M[:3, 3:] = Bc * gain
    E = expm(M * ts)
    alpha = math.exp(-ts / p.lag_s) if p.lag_s > 1e-9 else 0.0
    A = np.zeros((4, 4))
    A[:3, :] = E[:3, :]
    A[3, 3] = alpha
    B = np.array([[0.0], [0.0], [0.0], [1.0 - alpha]])
    C = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0]])
    return A, B, C


def vehicle_matrices(p: PendulumParams, ts: float) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of the vehicle without its payload on x = [v, a_f], input the acceleration
    setpoint (m/s^2): m_Q v' = k m_Q a_f - c_air v, a_f lagged as in :func:`discrete_matrices`."""
    E = expm(np.array([[-p.c_air / p.vehicle_mass_kg, p.input_gain], [0.0, 0.0]]) * ts)
    alpha = math.exp(-ts / p.lag_s) if p.lag_s > 1e-9 else 0.0
    A = np.array([[E[0, 0], E[0, 1]], [0.0, alpha]])
    return A, np.array([[0.0], [1.0 - alpha]])


def physical_model(p: PendulumParams, ts: float, method: str, **kw) -> LinearModel:
    A, B, C = discrete_matrices(p, ts)
    Ac, Bc = continuous_matrices(p)
    params = asdict(p)
    params.update(swing_frequency_hz=p.swing_frequency_hz, continuous={"A": Ac.tolist(), "B": Bc.tolist(),
                                                                         "state": ["v", "theta", "theta_dot"],
                                                                         "input": "F (N)"})
    params.update(kw.pop("params", {}))
    return LinearModel(A, B, C, ts, kind=ModelKind.PHYSICAL, method=method, params=params, **kw)


def params_from_model(model: LinearModel) -> PendulumParams:
    keys = PendulumParams.__dataclass_fields__
    try:
        return PendulumParams(**{k: float(model.params[k]) for k in keys})
    except KeyError as exc:
        raise ValueError(f"the model ({model.method}) carries no physical parameter {exc}") from None
