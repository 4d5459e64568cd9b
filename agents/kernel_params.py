"""Flatten the config's parameter dataclasses into the tuples the compiled kernels take."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from swarmrt.agents.individual import RobotLimits
from swarmrt.agents.params import IndividualParams, SwarmParams
from swarmrt.agents.swarm import SwarmLimits
from swarmrt.sim.world import RobotSpec

if TYPE_CHECKING:
    from swarmrt.runtime.config import RunConfig


def robot_limits(robot: RobotSpec, p: IndividualParams) -> RobotLimits:
    """The individual level's kernel parameters."""
    return RobotLimits(
        max_drive=robot.max_drive, max_turn=robot.max_turn, radius=robot.radius,
        stop_distance=p.stop_distance, walk_min=p.walk_min, walk_max=p.walk_max,
        cohesion_factor=p.cohesion_factor, pdc_step=p.pdc_step, pdc_radius=p.pdc_radius,
        pdc_clearance=p.pdc_clearance, pdc_cohesion_gain=p.pdc_cohesion_gain,
        return_spread=p.return_spread, path_length=p.path_length, path_width=p.path_width,
        yield_wait=p.yield_wait, member_margin=p.member_margin,
        leader_patience=p.leader_patience, uwb_patience=p.uwb_patience,
        radio_patience=p.radio_patience)


def swarm_limits(cfg: RunConfig) -> SwarmLimits:
    """The swarm level's kernel parameters, with what it takes from the other sections: the
    cohesion scale of the individual level, the UWB noise the motion agreement allows for,
    and the s_m weights of the system level."""
    robot, sensors, p = cfg.robot, cfg.sensors, cfg.swarm
    return SwarmLimits(
        sectors=p.sectors, th=p.th, k_e=p.k_e, k_e_after_stop=p.k_e_after_stop,
        stopped_back_weight=p.stopped_back_weight, stopped_back_cone=p.stopped_back_cone,
        stopped_back_lift=p.stopped_back_lift, k_c=p.k_c,
        decay=p.decay,
        hit_range=p.hit_range, score_smoothing=p.score_smoothing,
        min_evidence=p.min_evidence, motion_sigma=p.motion_sigma,
        uwb_noise=sensors.uwb_noise, uwb_bearing_noise=sensors.uwb_bearing_noise,
        mobility_sectors=p.mobility_sectors, gather_factor=p.gather_factor,
        gather_fraction=p.gather_fraction, max_hold=p.max_hold,
        leader_leg=p.leader_leg, core_fraction=p.core_fraction,
        member_hit_margin=p.member_hit_margin,
        trail_length=p.trail_length, pdc_radius=cfg.individual.pdc_radius,
        cohesion_factor=cfg.individual.cohesion_factor, alpha=cfg.system.alpha,
        beta=cfg.system.beta, gamma=cfg.system.gamma, radius=robot.radius,
        max_drive=robot.max_drive, answer_patience=cfg.individual.leader_patience)


def vfh_defaults(p: SwarmParams) -> np.ndarray:
    """The config's (th, k_e, k_c): every swarm's heading parameters in Methods A and B, and
    Method C's until its swarm policy first acts."""
    return np.array([p.th, p.k_e, p.k_c])
