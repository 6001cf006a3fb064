"""Numbers the paper reports, transcribed from its §III (J. Xu, G. Xie, W. Liu et al., "Ocean Diviner: A
Diffusion-Augmented Reinforcement Learning Framework for AUV Robust Control in Underwater Tasks").
They are the paper's values, not ours: the reproduction prints them beside its own measurements and
never asserts them.
"""

from __future__ import annotations

__all__ = ["PAPER_TABLE2", "PAPER_FIG5_S_SURFACE", "PAPER_FIG6", "PAPER_BUDGET", "PAPER_SOURCE"]

PAPER_SOURCE = "Xu et al., \"Ocean Diviner: A Diffusion-Augmented Reinforcement Learning Framework for AUV Robust Control in Underwater Tasks\""

#: Table II, "Performance comparison of Diffusion+RL using different low-level controllers under ES
#: and VES conditions": (controller, sea state) -> metric -> (mean, std). SDR in Mbit/s, EC in W,
#: SSN a count (the table's header says "(s)").
PAPER_TABLE2: dict[tuple[str, str], dict[str, tuple[float, float]]] = {
    ("s_surface", "es"): {"sdr_mbps": (105.1, 14.7), "ec_w": (362.5, 22.8), "ssn": (55.4, 9.5)},
    ("s_surface", "ves"): {"sdr_mbps": (101.0, 7.5), "ec_w": (352.2, 6.5), "ssn": (54.4, 6.5)},
    ("pid", "es"): {"sdr_mbps": (88.6, 7.2), "ec_w": (257.1, 17.6), "ssn": (44.5, 4.3)},
    ("pid", "ves"): {"sdr_mbps": (86.1, 7.6), "ec_w": (246.7, 20.5), "ssn": (43.6, 4.6)},
    ("smc", "es"): {"sdr_mbps": (41.9, 7.0), "ec_w": (225.7, 13.5), "ssn": (22.4, 3.1)},
    ("smc", "ves"): {"sdr_mbps": (12.8, 5.2), "ec_w": (173.0, 11.8), "ssn": (6.6, 2.7)},
}

#: §III-B on Fig. 5: the S-surface controller's tracking errors under Diffusion+RL, (mean, std) of
#: yaw (the paper gives no unit; radians would match our yaw_err_*) and depth (m).
PAPER_FIG5_S_SURFACE: dict[str, tuple[float, float]] = {"yaw": (0.12, 0.06), "depth": (1.59, 1.03)}

#: §III-B on Fig. 6: the Q-selected action (OA) and the worst candidate (CA4), one episode.
PAPER_FIG6: dict[str, dict[str, float]] = {
    "OA": {"expected_q": -1604.9, "sdr_mbps": 135.0, "ec_w": 419.0, "ssn": 74.0},
    "CA4": {"expected_q": -2119.8},
}

#: §III-A: the paper's training budget and machine. The paper states the 300 episodes, about 7 h and
#: the machine; the 1000-s episode is docs/DESIGN.md §5's reading of the task (the paper gives no episode
#: length), and RESULTS files say so.
PAPER_BUDGET: dict[str, object] = {
    "episodes": 300,
    "episode_s": 1000.0,  # not in the paper: docs/DESIGN.md §5
    "wall_h": 7.0,
    "machine": "Ryzen 9 5950X CPU + RTX 3060 GPU, Python 3.12",
}
