"""Parameters of the three levels; each dataclass is one section of the run config.

Defaults reproduce the paper's Method A where the paper gives values (th, k_e, k_c) and are
our documented choices elsewhere. Distances in metres, angles in radians, times in steps.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class IndividualParams:
    """Individual level: random walk, leader following, probabilistic density control."""

    stop_distance: float = 0.04
    """An IR reading below this stops a forward drive (m)."""
    walk_min: float = 0.10
    """Shortest random-walk leg (m)."""
    walk_max: float = 0.50
    """Longest random-walk leg (m)."""
    cohesion_factor: float = 1.1
    """Cohesion radius R_c(N) = cohesion_factor * pdc_radius * sqrt(N) for a swarm of N:
    followers farther than R_c from their leader walk back towards it (0.98 m for 20)."""
    pdc_step: float = 0.10
    """Length of a PDC move proposal (m)."""
    pdc_radius: float = 0.20
    """Neighbours closer than this count for the local density rho (m)."""
    pdc_clearance: float = 0.10
    """A proposal this close to a known neighbour is rejected outright (m)."""
    pdc_cohesion_gain: float = 40.0
    """Cohesion energy U(x) = gain * max(0, |x| - cohesion_radius)^2 (1/m^2)."""
    return_spread: float = 0.8
    """Followers walking back to the leader deviate up to this angle at random (rad)."""
    path_length: float = 0.30
    """Followers clear the leader's path up to this far ahead of it (m)."""
    path_width: float = 0.10
    """Half-width of the leader's path that followers clear: two body radii and 2 cm (m)."""
    yield_wait: int = 6
    """Steps a leader's drive waits for a member in its way before the leg is given up."""
    member_margin: float = 0.05
    """Allowance for the age of the broadcast member positions when the leader tells a
    member in its way from a wall (m)."""
    leader_patience: int = 12
    """Steps without any swarm command before a ready leader walks on its own."""
    uwb_patience: int = 20
    """Steps without a UWB fix to the leader before a follower explores alone."""
    radio_patience: int = 30
    """Steps without any plan from the system agent before a robot explores alone."""


@dataclass(frozen=True)
class SwarmParams:
    """Swarm level: VFH + fuzzy inference heading selection (Section III-C)."""

    sectors: int = 36
    """Number N of angular sectors theta_i."""
    th: float = 0.5
    """Safety threshold of the fuzzy soft threshold (paper default 0.5)."""
    k_e: float = 10.0
    """Von Mises concentration of the exploration term P_e (paper default 10.0)."""
    k_e_after_stop: float = 0.0
    """Concentration of P_e, still centred on the leader's heading, for the decision after a
    leg blocked before half its length. 0 (the default, our stuck-recovery rule): P_e is
    flat, a dead end may be left the way the swarm came. The paper keeps P_e after every leg
    (k_e). Values between ask for the open direction nearest the blocked one (a wall followed,
    a narrow exit taken); measured in docs/what_we_tried.md, "The paper's P_e after a blocked
    leg"."""
    stopped_back_weight: float = 1.0
    """For the decision after a leg blocked before half its length, P_e's weight on the
    sectors within ``stopped_back_cone`` of the way the swarm came (the trail bearing), while
    fewer than ``stopped_back_lift`` legs in a row were blocked. 1 (the default): no weight,
    P_e stays flat. Below 1: a leader blocked once keeps going on rather than back (a neck's
    funnel), and after repeated blocks may go back (a dead end's way out); measured and not
    kept: docs/what_we_tried.md, "Not turning back after a stopped leg"."""
    stopped_back_cone: float = 1.2
    """Half-width (rad) of the back cone ``stopped_back_weight`` applies to."""
    stopped_back_lift: int = 2
    """The back weight applies to the 1st .. (lift - 1)-th blocked leg in a row."""
    k_c: float = 5.0
    """Steepness of the fuzzy soft threshold (collision suppression, paper default 5.0)."""
    decay: float = 0.97
    """Per-step decay of the weight of remembered IR hits."""
    hit_range: float = 1.0
    """Hits farther than this from the leader are forgotten; weight falls linearly to 0 (m)."""
    memory: int = 96
    """Most recent IR hits kept in the leader-frame obstacle memory."""
    score_smoothing: float = 0.1
    """EMA factor of the per-member collision, motion and exploration measures."""
    min_evidence: float = 0.5
    """A member scores its sector once the weight of its motion evidence reaches this (the
    EMA of its updates: 0.5 is about 7 updates at score_smoothing 0.1)."""
    motion_sigma: float = 0.04
    """Prediction error (m) at which motion agreement m falls to exp(-1)."""
    mobility_sectors: int = 8
    """Sectors around the leader over which the mobility score s_m is aggregated."""
    gather_factor: float = 1.2
    """Members within gather_factor * R_c(N) of the leader count as gathered (R_c: the
    cohesion radius of the swarm's size, [individual] cohesion_factor)."""
    gather_fraction: float = 0.6
    """The leader holds until this fraction of the located members is gathered."""
    max_hold: int = 8
    """The leader holds for the swarm to gather at most this many steps in a row."""
    leader_leg: float = 0.20
    """Distance the leader drives per heading decision (m)."""
    core_fraction: float = 0.5
    """Members closer to the leader than this fraction of the cohesion radius are the
    swarm's core and explore no mobility sector (score none). 0.5 (0.49 m for 20 robots):
    on the scripted T map 17 of 32 first branches happen at the junction and 6 swarms never
    branch, against 14 and 12 with 0.7, still 3 in the corridor (0.4 puts 5 there); B - A
    rose in Environments A and B on three seed sets (docs/what_we_tried.md, "The core
    fraction, taken from 0.7 to 0.5")."""
    member_hit_margin: float = 0.05
    """An IR hit or blocked drive within one body radius plus this of a member's reported
    position is that member, not an obstacle, and stays out of the hit memory (m)."""
    trail_length: float = 1.0
    """The way the swarm came (its back direction) is the bearing of the leader's path this
    far behind it (m)."""


@dataclass(frozen=True)
class SystemParams:
    """System level: branch / integrate / maintain (Section III-D, eq. 1)."""

    branching: bool = False
    """Branching and merging on (Method B) or off (Method A)."""
    alpha: float = -1.0
    """Weight of the collision fraction c_i in s_m (negative: collisions reduce mobility)."""
    beta: float = 1.0
    """Weight of the motion agreement m_i in s_m."""
    gamma: float = 1.0
    """Weight of the exploration contribution e_i in s_m."""
    th_b: int = 10
    """A swarm of at least th_b robots may branch."""
    th_i: int = 5
    """A swarm of at most th_i robots integrates (merges) into a swarm it meets; a branch
    leaves at least th_i robots in each part. With th_b = 10 the smallest swarm a branch
    makes (5) is one that integrates again when it meets another."""
    good_score: float = 0.55
    """A sector whose members' mean s_m is at or above this is well scored; one below it
    is no direction to branch into."""
    direction_needs_score: bool = True
    """Whether each direction a swarm branches into must hold a sector where members were
    seen moving freely (s_m >= good_score). True (the default): a swarm branches where its
    members found two ways on. False: any open run of sectors that no member scored poorly
    is a direction; measured and not kept, because unknown looks open (a corridor's unseen
    sides): docs/what_we_tried.md, "Branching on open sectors alone"."""
    open_score: float = 0.5
    """A sector whose mean fuzzy membership mu (VFH, Section III-C) is at or above this is
    open: by the swarm's own safety threshold th, more traversable than not."""
    back_cone: float = 1.2
    """Sectors whose centres lie within this angle of the way the swarm came are not a
    direction to branch into, nor a way out of a dead end (rad; 69 deg)."""
    dead_end_steps: int = 30
    """Steps a swarm must see no open sector outside its back cone to be at a dead end."""
    cooldown: int = 150
    """Steps after a branch or merge during which the swarms involved do not restructure."""
    decision_period: int = 10
    """The system agent evaluates branch / merge every this many steps."""
    contact_range: float = 1.5
    """Leaders closer than this (UWB) are in contact for merging and joining (m)."""
    contact_memory: int = 40
    """A UWB contact is remembered for this many steps."""
    lost_after: int = 40
    """A robot not heard from for this many steps leaves its swarm."""
    reform: bool = True
    """A robot in no swarm that is heard and near no leader founds a swarm of its own when a
    swarm agent is free and fewer than ``swarm_agents`` swarms exist (Method A: while none
    does), one per decision; robots near it then join it. Without it, swarms that dissolved
    in a radio outage never form again (docs/study.md). Not in the paper, which has no
    outages; the references (random, levy, frontier) never form swarms."""
    reform_wait: int = 40
    """Steps a robot must have been heard, in no swarm and near no leader, at every decision,
    before it founds a swarm: as long as a UWB contact is remembered (``contact_memory``), so
    that a contact with a leader it had, reported late or lost in a burst, is heard first and
    it joins instead. 0: found at the first decision (the first rule: under bursty loss with
    a delay, robots back from a burst founded one-robot swarms that merged again a few
    decisions later, 33 merges an episode at loss 0.5 in bursts with delay 20 in
    Environment B; README.md, the study)."""
    swarm_agents: int = 4
    """Size of the swarm-agent pool: at most this many swarms exist at once. With th_b = 10,
    20 robots split in halves into at most four swarms of five."""
