"""The paper's own numbers, for ``tables.md`` to print beside ours.

Source: the DPA-FTG paper ("Diffusion Policy Augmented by Fast Trajectory Generation"; the project's seed text
``shared/seed/000_254b6753ad46dc86.txt``), section "Experiments", real hardware, 5 trials per shape:

- Table 1 (``tab:hier_vs_rdp``): per-trial Execution Speed (x human), Execution Quality (0-3) and Peak ||F||max (N)
  of DPA-FTG and RDP on Sq-1..5, Ci-1..5, Oc-1..5, and their means;
- Table 2 (``tab:method_comparison``): Episode Completion (%), Task Success (%), Mean Execution Quality, Mean
  Execution Speed, Mean Peak ||F||max (N) per method over 15 in-distribution trials (BC: NA);
- Table 3 (``tab:ablations``): the same columns for the full method and its four ablations;
- Table 4 (``tab:generalization``): Episode Completion (%), Task Success (%), Mean Execution Quality on the
  unseen Hexagon and Triangle, 5 trials each (BC: NA);
- Table 5 (``tab:failure_outcomes``): Success / Unsafe Completion / Abort counts out of the 10 zero-shot trials.

None stands for the paper's "NA". Rates here are the paper's percentages; our tables show fractions and
percent as the column says.
"""

from __future__ import annotations

__all__ = ["TABLE1", "TABLE1_MEAN", "TABLE2", "TABLE3", "TABLE4", "TABLE5", "TRIALS"]

TRIALS = {"in_distribution": 15, "per_unseen_shape": 5}

# trial label -> (speed, quality, peak force N), for DPA-FTG and RDP
TABLE1: dict[str, dict[str, tuple[float, int, float]]] = {
    "DPA-FTG": {
        "Sq-1": (0.86, 3, 26), "Sq-2": (0.84, 3, 25), "Sq-3": (0.87, 3, 24), "Sq-4": (0.85, 2, 31),
        "Sq-5": (0.83, 3, 27), "Ci-1": (0.82, 3, 28), "Ci-2": (0.84, 3, 26), "Ci-3": (0.86, 2, 30),
        "Ci-4": (0.88, 3, 27), "Ci-5": (0.83, 3, 29), "Oc-1": (0.85, 3, 25), "Oc-2": (0.87, 2, 32),
        "Oc-3": (0.89, 3, 26), "Oc-4": (0.86, 2, 33), "Oc-5": (0.84, 3, 27)},
    "RDP": {
        "Sq-1": (0.90, 1, 50), "Sq-2": (0.92, 1, 52), "Sq-3": (0.89, 1, 47), "Sq-4": (0.91, 2, 38),
        "Sq-5": (0.86, 2, 36), "Ci-1": (0.88, 1, 49), "Ci-2": (0.90, 1, 45), "Ci-3": (0.93, 1, 53),
        "Ci-4": (0.91, 1, 51), "Ci-5": (0.87, 2, 37), "Oc-1": (0.89, 1, 46), "Oc-2": (0.85, 1, 44),
        "Oc-3": (0.88, 2, 39), "Oc-4": (0.92, 1, 48), "Oc-5": (0.84, 2, 35)},
}
TABLE1_MEAN = {"DPA-FTG": (0.85, 2.73, 27.7), "RDP": (0.89, 1.33, 44.7)}

# name -> (completion %, success %, mean quality, mean speed, mean peak force N)
Row5 = tuple[float | None, float | None, float | None, float | None, float | None]
TABLE2: dict[str, Row5] = {
    "DPA-FTG": (100.0, 100.0, 2.73, 0.85, 27.7),
    "RDP": (100.0, 33.3, 1.33, 0.89, 44.7),
    "DP w/ Force": (86.7, 20.0, 1.13, 0.79, 46.0),
    "DP-Vanilla": (66.7, 13.3, 0.80, 0.72, 50.5),
    "BC": (None, None, None, None, None),
}
TABLE3: dict[str, Row5] = {
    "DPA-FTG": (100.0, 100.0, 2.73, 0.85, 27.7),
    "w/o Task Selection": (100.0, 53.3, 1.67, 0.87, 41.2),
    "w/o Fast-Loop Force": (100.0, 73.3, 2.13, 0.86, 34.5),
    "w/o VQ Quantization": (93.3, 60.0, 1.80, 0.83, 38.7),
    "w/o Weight Transfer": (86.7, 46.7, 1.47, 0.80, 42.5),
}
# name -> shape -> (completion %, success %, mean quality)
TABLE4: dict[str, dict[str, tuple[float | None, float | None, float | None]]] = {
    "DPA-FTG": {"hexagon": (100.0, 80.0, 2.40), "triangle": (80.0, 60.0, 1.80)},
    "RDP": {"hexagon": (80.0, 20.0, 1.00), "triangle": (60.0, 0.0, 0.60)},
    "DP w/ Force": {"hexagon": (60.0, 20.0, 0.80), "triangle": (40.0, 0.0, 0.40)},
    "DP-Vanilla": {"hexagon": (40.0, 0.0, 0.40), "triangle": (20.0, 0.0, 0.20)},
    "BC": {"hexagon": (None, None, None), "triangle": (None, None, None)},
}
# name -> (success, unsafe completion, abort) out of 10 zero-shot trials
TABLE5: dict[str, tuple[int, int, int]] = {
    "DPA-FTG": (7, 2, 1),
    "RDP": (1, 6, 3),
    "DP w/ Force": (1, 4, 5),
    "DP-Vanilla": (0, 3, 7),
}
