"""The evaluation's tables from synthetic trial rows: every number of the paper's tables and its aggregation
rules (quality of aborts = 0 in the mean; speed and peak force over completed trials only; success =
completed and quality >= 2), the protocol's trials and seeds, and the Markdown."""

from __future__ import annotations

import numpy as np
import pytest

from dpaftg_ctrl.config.errors import ConfigError
from dpaftg_ctrl.evaluation.aggregate import apply_speed_reference, build_tables, reference_times
from dpaftg_ctrl.evaluation.protocol import load_protocol, parse_protocol
from dpaftg_ctrl.evaluation.report import render_markdown

PROTOCOL = """
name: synthetic
in_distribution: {shapes: [square, circle, octagon], trials_per_shape: 5}
zero_shot: {shapes: [hexagon, triangle], trials_per_shape: 5}
methods: {DPA-FTG: runs/dpaftg, RDP: runs/rdp, DP-Vanilla: runs/dp}
ablations: {w/o Task Selection: runs/fixed}
rival: RDP
reference_times: {square: 10.0, circle: 10.0, octagon: 10.0, hexagon: 10.0, triangle: 10.0}
"""
# The paper's Table 1 (speed, quality, peak force per trial; Sq-1..5, Ci-1..5, Oc-1..5), all trials completed
OURS = [(0.86, 3, 26), (0.84, 3, 25), (0.87, 3, 24), (0.85, 2, 31), (0.83, 3, 27), (0.82, 3, 28), (0.84, 3, 26),
        (0.86, 2, 30), (0.88, 3, 27), (0.83, 3, 29), (0.85, 3, 25), (0.87, 2, 32), (0.89, 3, 26), (0.86, 2, 33),
        (0.84, 3, 27)]
RDP = [(0.90, 1, 50), (0.92, 1, 52), (0.89, 1, 47), (0.91, 2, 38), (0.86, 2, 36), (0.88, 1, 49), (0.90, 1, 45),
       (0.93, 1, 53), (0.91, 1, 51), (0.87, 2, 37), (0.89, 1, 46), (0.85, 1, 44), (0.88, 2, 39), (0.92, 1, 48),
       (0.84, 2, 35)]
IN_SHAPES = ("square", "circle", "octagon")


def row(entry, set_name, shape, i, *, quality, peak, speed=None, aborted=False, incomplete=False, cause=""):
    completed = not aborted and not incomplete
    outcome = "abort" if aborted else "incomplete" if incomplete else ("success" if quality >= 2
                                                                         else "unsafe_completion")
    seed = 100 + 1000 * ("square", "circle", "octagon", "hexagon", "triangle").index(shape) + i
    return {"entry": entry, "set": set_name, "shape": shape, "seed": seed, "trial": i,
            "label": f"{shape[:2].capitalize()}-{i + 1}", "completed": completed,
            "quality": 0 if not completed else quality, "success": completed and quality >= 2,
            "peak_force_n": float(peak), "duration_s": 10.0 / speed if speed else 40.0, "speed": None,
            "outcome": outcome, "abort_reason": cause if aborted else ""}


def in_dist(entry, table):
    return [row(entry, "in_distribution", IN_SHAPES[k // 5], k % 5, quality=q, peak=f, speed=s)
            for k, (s, q, f) in enumerate(table)]


def zero_shot(entry, spec):
    """spec: shape -> list of (quality, peak, kind) with kind '' completed, 'abort:<cause>' or 'incomplete'."""
    out = []
    for shape, trials in spec.items():
        for i, (q, f, kind) in enumerate(trials):
            out.append(row(entry, "zero_shot", shape, i, quality=q, peak=f, speed=0.8,
                           aborted=kind.startswith("abort"), incomplete=kind == "incomplete",
                           cause=kind.partition(":")[2]))
    return out


# DP-Vanilla: 10 completed (8 at quality 1, 2 at quality 2), 5 aborts with large forces (excluded from the
# force and speed means); the paper's 66.7 % / 13.3 % / 0.80
DP_COMPLETED = [(0.70, 1, 52), (0.72, 1, 49), (0.74, 1, 55), (0.71, 1, 48), (0.73, 2, 38), (0.70, 1, 58),
                (0.75, 1, 51), (0.69, 2, 39), (0.74, 1, 60), (0.72, 1, 55)]


def dp_vanilla_rows():
    rows = []
    completed_slots = [(s, i) for s in IN_SHAPES for i in range(5)][:10]
    abort_slots = [(s, i) for s in IN_SHAPES for i in range(5)][10:]
    for (shape, i), (s, q, f) in zip(completed_slots, DP_COMPLETED, strict=True):
        rows.append(row("DP-Vanilla", "in_distribution", shape, i, quality=q, peak=f, speed=s))
    for shape, i in abort_slots:
        rows.append(row("DP-Vanilla", "in_distribution", shape, i, quality=0, peak=95.0, aborted=True,
                        cause="excessive_force"))
    return rows


ABLATION = [(0.87, 2 if k < 8 else 1, 38 + k % 5) for k in range(15)]
ZS_OURS = {"hexagon": [(3, 25, ""), (3, 26, ""), (3, 27, ""), (2, 31, ""), (1, 44, "")],
           "triangle": [(3, 27, ""), (3, 26, ""), (2, 33, ""), (1, 46, ""), (0, 70, "abort:excessive_force")]}
ZS_RDP = {"hexagon": [(2, 38, ""), (1, 47, ""), (1, 49, ""), (1, 51, ""), (0, 80, "abort:excessive_force")],
          "triangle": [(1, 45, ""), (1, 52, ""), (1, 50, ""), (0, 75, "abort:excessive_force"),
                       (0, 20, "abort:joint_limit")]}
ZS_DP = {"hexagon": [(1, 52, ""), (1, 55, ""), (0, 90, "abort:excessive_force"), (0, 30, "incomplete"),
                     (0, 92, "abort:excessive_force")],
         "triangle": [(1, 58, ""), (0, 91, "abort:excessive_force"), (0, 95, "abort:excessive_force"),
                      (0, 88, "abort:excessive_force"), (0, 15, "abort:joint_limit")]}


@pytest.fixture(scope="module")
def tables():
    protocol = parse_protocol(PROTOCOL)
    rows = (in_dist("DPA-FTG", OURS) + in_dist("RDP", RDP) + dp_vanilla_rows() + in_dist("w/o Task Selection",
                                                                                         ABLATION)
            + zero_shot("DPA-FTG", ZS_OURS) + zero_shot("RDP", ZS_RDP) + zero_shot("DP-Vanilla", ZS_DP))
    refs = reference_times(rows, protocol)
    scored = apply_speed_reference(rows, refs)
    return protocol, scored, build_tables(scored, protocol)


def by_name(rows, name):
    return next(r for r in rows if r["name"] == name)


def test_speed_is_the_reference_time_over_the_trial_time_for_completed_trials_only(tables):
    _, rows, _ = tables
    ours = [r for r in rows if r["entry"] == "DPA-FTG" and r["set"] == "in_distribution"]
    np.testing.assert_allclose([r["speed"] for r in ours], [s for s, _, _ in OURS])
    assert all(r["speed"] is None for r in rows if not r["completed"])


def test_method_comparison_reproduces_the_papers_table_2_rows(tables):
    _, _, t = tables
    ours, rdp, dp = (by_name(t["method_comparison"], n) for n in ("DPA-FTG", "RDP", "DP-Vanilla"))
    assert ours["trials"] == rdp["trials"] == dp["trials"] == 15
    assert ours["completion_pct"] == 100.0 and ours["success_pct"] == 100.0
    assert ours["mean_quality"] == pytest.approx(41 / 15)  # 2.73
    assert ours["mean_speed"] == pytest.approx(np.mean([s for s, _, _ in OURS]))
    assert round(ours["mean_speed"], 2) == 0.85 and round(ours["mean_peak_force_n"], 1) == 27.7
    assert rdp["completion_pct"] == 100.0 and rdp["success_pct"] == pytest.approx(100 / 3)  # 5 of 15
    assert rdp["mean_quality"] == pytest.approx(20 / 15)  # 1.33
    assert round(rdp["mean_speed"], 2) == 0.89 and round(rdp["mean_peak_force_n"], 1) == 44.7
    # aborts: quality 0 in the mean, excluded from the speed and peak-force means
    assert dp["completion_pct"] == pytest.approx(200 / 3)  # 66.7
    assert dp["success_pct"] == pytest.approx(200 / 15)  # 13.3
    assert dp["mean_quality"] == pytest.approx(0.8)
    assert dp["mean_peak_force_n"] == pytest.approx(np.mean([f for _, _, f in DP_COMPLETED]))
    assert dp["mean_speed"] == pytest.approx(np.mean([s for s, _, _ in DP_COMPLETED]))


def test_per_trial_table_pairs_ours_and_the_rival_trial_by_trial(tables):
    _, _, t = tables
    pt = t["per_trial"]
    assert (pt["ours"], pt["rival"]) == ("DPA-FTG", "RDP")
    assert [r["trial"] for r in pt["rows"]] == [f"{s}-{i}" for s in ("Sq", "Ci", "Oc") for i in range(1, 6)]
    for line, o, r in zip(pt["rows"], OURS, RDP, strict=True):
        assert (line["ours"]["speed"], line["ours"]["quality"], line["ours"]["peak_force_n"]) == \
            pytest.approx(o)
        assert (line["rival"]["speed"], line["rival"]["quality"], line["rival"]["peak_force_n"]) == \
            pytest.approx(r)
    assert round(pt["mean"]["ours"]["quality"], 2) == 2.73 and round(pt["mean"]["rival"]["quality"], 2) == 1.33


def test_ablation_table_starts_with_the_full_method(tables):
    _, _, t = tables
    assert [r["name"] for r in t["ablations"]] == ["DPA-FTG", "w/o Task Selection"]
    abl = t["ablations"][1]
    assert abl["completion_pct"] == 100.0 and abl["success_pct"] == pytest.approx(800 / 15)  # 53.3
    assert abl["mean_quality"] == pytest.approx(23 / 15)
    assert abl["mean_peak_force_n"] == pytest.approx(np.mean([f for _, _, f in ABLATION]))


def test_generalization_table_reproduces_the_papers_table_4(tables):
    _, _, t = tables
    gen = t["generalization"]
    assert gen["shapes"] == ["hexagon", "triangle"]
    assert [r["name"] for r in gen["rows"]] == ["DPA-FTG", "RDP", "DP-Vanilla"]  # the methods, not ablations
    expect = {"DPA-FTG": {"hexagon": (100, 80, 2.4), "triangle": (80, 60, 1.8)},
              "RDP": {"hexagon": (80, 20, 1.0), "triangle": (60, 0, 0.6)},
              "DP-Vanilla": {"hexagon": (40, 0, 0.4), "triangle": (20, 0, 0.2)}}
    for r in gen["rows"]:
        for shape, (comp, succ, qual) in expect[r["name"]].items():
            s = r["per_shape"][shape]
            assert s["trials"] == 5
            assert (s["completion_pct"], s["success_pct"], s["mean_quality"]) == pytest.approx((comp, succ, qual))


def test_failure_table_reproduces_the_papers_table_5_with_causes(tables):
    _, _, t = tables
    f = {r["name"]: r for r in t["failure_outcomes"]}
    assert (f["DPA-FTG"]["success"], f["DPA-FTG"]["unsafe_completion"], f["DPA-FTG"]["abort"]) == (7, 2, 1)
    assert (f["RDP"]["success"], f["RDP"]["unsafe_completion"], f["RDP"]["abort"]) == (1, 6, 3)
    assert f["RDP"]["abort_causes"] == {"excessive_force": 2, "joint_limit": 1}
    dp = f["DP-Vanilla"]
    assert (dp["success"], dp["unsafe_completion"], dp["abort"], dp["incomplete"], dp["trials"]) == (0, 3, 6, 1, 10)
    assert dp["abort_causes"] == {"excessive_force": 5, "joint_limit": 1}


def test_markdown_shows_the_numbers_as_the_paper_prints_them(tables):
    _, _, t = tables
    md = render_markdown(t, refs={"square": 10.0}, cell="configs/cells/sim_pair.yaml", quick=False)
    assert "| DPA-FTG | 15 | 100.0 | 100.0 | 2.73 | 0.85 | 27.7 |" in md
    assert "| RDP | 15 | 100.0 | 33.3 | 1.33 | 0.89 | 44.7 |" in md
    assert "| DP-Vanilla | 15 | 66.7 | 13.3 | 0.80 |" in md
    assert "| Sq-1 | 0.86 | 3 | 26.0 | 0.90 | 1 | 50.0 |" in md
    assert "| DPA-FTG | 7/10 | 2/10 | 1/10 | 0/10 | excessive_force 1 |" in md
    assert "| DPA-FTG | 100.0 | 80.0 | 2.40 | 80.0 | 60.0 | 1.80 |" in md
    assert "||" not in md.replace("|---|", "")  # no stray pipes inside cells


def test_an_entry_without_trials_reads_na():
    protocol = parse_protocol(PROTOCOL)
    t = build_tables(in_dist("DPA-FTG", OURS), protocol)
    rdp = by_name(t["method_comparison"], "RDP")
    assert rdp["trials"] == 0 and rdp["success_pct"] is None and rdp["mean_peak_force_n"] is None
    assert all(line["rival"] is None for line in t["per_trial"]["rows"])
    md = render_markdown(t, refs={}, cell="c", quick=True)
    assert "| RDP | 0 | NA | NA | NA | NA | NA |" in md


def test_protocol_trials_are_paired_across_entries_with_fixed_seeds():
    protocol = parse_protocol(PROTOCOL.replace("reference_times: {square: 10.0, circle: 10.0, octagon: 10.0, "
                                               "hexagon: 10.0, triangle: 10.0}", ""))
    trials = protocol.trials()
    # 3 methods x (15 + 10), 1 ablation x 15, and a reference run of the expert on all 25 (no entry is it)
    assert len(trials) == 3 * 25 + 15 + 25
    ref = protocol.reference_entry_name()
    assert ref == "reference:expert" and protocol.spec_of(ref) == "expert"
    seeds = {}
    for t in trials:
        seeds.setdefault(t.entry, []).append((t.set, t.shape, t.seed))
    for entry, s in seeds.items():
        if entry != "w/o Task Selection":
            assert s == seeds["DPA-FTG"], entry
    assert len({t.seed for t in trials}) == 25  # five shapes, five seeds each
    assert [t.label for t in trials[:6]] == ["Sq-1", "Sq-2", "Sq-3", "Sq-4", "Sq-5", "Ci-1"]
    quick = protocol.trials(quick=True)
    assert {(t.set, t.shape) for t in quick} == {("in_distribution", "square"), ("zero_shot", "hexagon")}


def test_reference_time_from_the_expert_entry():
    protocol = parse_protocol("methods: {Expert: expert, DPA-FTG: runs/d}\n")
    assert protocol.reference_entry_name() is None
    rows = [row("Expert", "in_distribution", "square", 0, quality=3, peak=20, speed=0.5),  # 20 s
            row("Expert", "in_distribution", "square", 1, quality=3, peak=20, speed=1.0),  # 10 s
            row("Expert", "in_distribution", "circle", 0, quality=0, peak=20, aborted=True),
            row("DPA-FTG", "in_distribution", "square", 0, quality=3, peak=20, speed=0.6)]
    refs = reference_times(rows, protocol)
    assert refs == {"square": pytest.approx(15.0)}
    scored = apply_speed_reference(rows, refs)
    assert scored[3]["speed"] == pytest.approx(15.0 / (10.0 / 0.6))
    assert scored[2]["speed"] is None


def test_bad_protocols_are_refused_with_their_line():
    with pytest.raises(ConfigError, match=r"<string>:2: .*rival 'X' is not one of the methods"):
        parse_protocol("methods: {A: expert}\nrival: X\n")
    with pytest.raises(ConfigError, match="trials_per_shape"):
        parse_protocol("methods: {A: expert}\nzero_shot: {shapes: [hexagon], trials_per_shape: 0}\n")
    with pytest.raises(ConfigError, match="methods"):
        parse_protocol("name: empty\n")


def test_the_shipped_protocols_are_valid_and_follow_the_paper():
    paper = load_protocol("configs/eval/paper.yaml")
    assert list(paper.methods) == ["DPA-FTG", "RDP", "DP w/ Force", "DP-Vanilla", "BC"]
    assert len(paper.ablations) == 4 and (paper.ours_name, paper.rival_name) == ("DPA-FTG", "RDP")
    trials = paper.trials()
    assert sum(t.entry == "DPA-FTG" and t.set == "in_distribution" for t in trials) == 15
    assert sum(t.entry == "DPA-FTG" and t.set == "zero_shot" for t in trials) == 10
    assert len(trials) == 5 * 25 + 4 * 15 + 25  # methods, ablations (in distribution), the expert reference
    expert = load_protocol("configs/eval/expert.yaml")
    assert expert.reference_entry_name() is None and len(expert.trials()) == 25
