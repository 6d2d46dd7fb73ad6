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


def test_markdown_shows_the_numbers_beside_the_papers_with_intervals(tables):
    _, _, t = tables
    md = render_markdown(t, refs={"square": 10.0}, cell="configs/cells/sim_pair.yaml", quick=False)
    # ours (percent [Wilson 95 %], mean ± std), then the paper's figure
    assert "| DPA-FTG | 15 | 100.0 [79.6, 100.0] | 100.0 | 100.0 [79.6, 100.0] | 100.0 | 2.73 ± 0.46 | 2.73 |" in md
    assert "| RDP | 15 | 100.0 [79.6, 100.0] | 100.0 | 33.3 [15.2, 58.3] | 33.3 | 1.33 ± 0.49 | 1.33 |" in md
    assert "| DP-Vanilla | 15 | 66.7 [41.7, 84.8] | 66.7 | 13.3 [3.7, 37.9] | 13.3 | 0.80 ± 0.68 | 0.80 |" in md
    assert "44.7 ± 6.2 | 44.7 |" in md  # RDP's peak force over its 15 completed trials
    assert "0.72 ± 0.02 (n 10) | 0.72 |" in md  # DP-Vanilla's speed: over its 10 completed trials only
    assert "| Sq-1 | 0.86 | 3 | 26.0 | 0.90 | 1 | 50.0 | 0.86 / 3 / 26 | 0.90 / 1 / 50 |" in md
    assert "| DPA-FTG | 7/10 [40, 89]% | 7/10 | 2/10 [6, 51]% | 2/10 | 1/10 [2, 40]% | 1/10 |" in md
    assert "| DPA-FTG | 5 | 100.0 [56.6, 100.0] | 100 | 80.0 [37.6, 96.4] | 80 | 2.40 ± 0.89 | 2.40 |" in md
    for n in range(1, 6):
        assert f"## Table {n}:" in md
    assert "||" not in md.replace("|---|", "")  # no stray pipes inside cells


def test_every_rate_has_its_wilson_interval_and_every_mean_its_spread(tables):
    _, _, t = tables
    ours, rdp = (by_name(t["method_comparison"], n) for n in ("DPA-FTG", "RDP"))
    assert ours["success_ci"] == pytest.approx([0.7961, 1.0], abs=1e-4)
    assert rdp["success_ci"] == pytest.approx([0.1518, 0.5829], abs=1e-4)
    assert ours["quality_std"] == pytest.approx(np.std([q for _, q, _ in OURS], ddof=1))
    assert ours["peak_force_std_n"] == pytest.approx(np.std([f for _, _, f in OURS], ddof=1))
    assert ours["speed_n"] == 15 and ours["completed"] == 15 and rdp["succeeded"] == 5
    hexagon = t["generalization"]["rows"][0]["per_shape"]["hexagon"]
    assert hexagon["success_ci"] == pytest.approx([0.3755, 0.9638], abs=1e-4)  # 4 of 5
    f = {r["name"]: r for r in t["failure_outcomes"]}
    assert f["DPA-FTG"]["ci"]["abort"] == pytest.approx([0.0179, 0.4042], abs=1e-4)  # 1 of 10


def test_paired_comparison_counts_discordant_seeds(tables):
    _, _, t = tables
    pairs = {(p["set"], p["other"]): p for p in t["paired"]}
    rdp = pairs[("in_distribution", "RDP")]
    # DPA-FTG succeeds on all 15; RDP on 5 of the same seeds
    assert (rdp["pairs"], rdp["both"], rdp["ours_only"], rdp["other_only"]) == (15, 5, 10, 0)
    assert rdp["mcnemar_p"] == pytest.approx(2 / 2 ** 10)
    zs = pairs[("zero_shot", "RDP")]
    assert zs["pairs"] == 10 and zs["both"] + zs["ours_only"] == 7
    assert pairs[("zero_shot", "w/o Task Selection")]["pairs"] == 0  # the ablation ran no zero-shot trials


def test_results_json_has_the_issues_form_and_its_check_catches_faults(tables):
    from dpaftg_ctrl.evaluation.results import build_results, validate_results

    _, _, t = tables
    doc = build_results(t)
    assert validate_results(doc) == []
    assert list(doc["methods"]) == ["DPA-FTG", "RDP", "DP-Vanilla", "w/o Task Selection"]
    ours = doc["methods"]["DPA-FTG"]
    assert set(ours) == {"in_distribution", "hexagon", "triangle"}
    block = ours["in_distribution"]
    assert {"completion", "success", "success_ci", "quality", "speed", "peak_force_n", "trials"} <= set(block)
    assert (block["completion"], block["success"], block["trials"]) == (1.0, 1.0, 15)
    assert block["success_ci"] == pytest.approx([0.7961, 1.0], abs=1e-4)
    assert block["quality"] == pytest.approx(41 / 15, abs=1e-4)
    assert block["peak_force_n"] == pytest.approx(np.mean([f for _, _, f in OURS]), abs=1e-3)  # 27.7
    assert ours["triangle"]["success"] == 0.6 and ours["triangle"]["completion"] == 0.8
    assert doc["methods"]["RDP"]["in_distribution"]["success"] == pytest.approx(1 / 3, abs=1e-6)
    abl = doc["methods"]["w/o Task Selection"]["hexagon"]  # not run zero-shot: an empty block
    assert abl["trials"] == 0 and abl["success"] is None and abl["success_ci"] is None
    import copy

    bad = copy.deepcopy(doc)
    bad["methods"]["RDP"]["in_distribution"]["success"] = 33.3  # percent, not a fraction
    del bad["methods"]["DP-Vanilla"]["triangle"]
    bad["methods"]["DPA-FTG"]["hexagon"]["success_ci"] = [0.9, 1.0]  # does not hold 0.8
    faults = validate_results(bad)
    assert any("RDP.in_distribution.success" in f for f in faults)
    assert any("DP-Vanilla.triangle: missing" in f for f in faults)
    assert any("DPA-FTG.hexagon.success_ci" in f for f in faults)
    assert validate_results({"methods": {"Ours": {}}})[0].startswith("methods: no entry 'DPA-FTG'")


def test_agreement_with_the_paper_by_interval(tables):
    from dpaftg_ctrl.evaluation.agreement import compare_with_paper

    _, _, t = tables
    agr = compare_with_paper(t)
    assert agr["disagreements"] == 0  # the synthetic rows are the paper's own tables
    orders = {(o["better"], o["worse"]): o["verdict"] for o in agr["orderings"]}
    assert orders[("DPA-FTG", "RDP")] == "reproduced"  # [79.6, 100] vs [15.2, 58.3]
    assert orders[("RDP", "DP w/ Force")] == "missing"  # no DP w/ Force entry in this protocol
    assert orders[("DPA-FTG", "w/o Task Selection")] == "reproduced"
    worse = dict(t)
    worse["method_comparison"] = [dict(r) for r in t["method_comparison"]]
    rdp = by_name(worse["method_comparison"], "RDP")
    rdp.update(succeeded=15, success_pct=100.0, success_ci=[0.7961, 1.0])
    agr2 = compare_with_paper(worse)
    off = [c for c in agr2["rates"] if c["verdict"] != "consistent"]
    assert [(c["name"], c["rate"], c["verdict"]) for c in off] == [("RDP", "Task Success", "above paper")]
    assert {(o["better"], o["worse"]): o["verdict"] for o in agr2["orderings"]}[("DPA-FTG", "RDP")] == "tied"


def test_the_papers_numbers_agree_with_themselves():
    """The data module against the paper's own arithmetic: Table 1's means, Table 2 = Table 3's first row,
    Table 4's rates of 5 trials against Table 5's counts of 10."""
    from dpaftg_ctrl.evaluation import paper_tables as paper

    for name, trials in paper.TABLE1.items():
        assert len(trials) == 15
        means = [np.mean([v[i] for v in trials.values()]) for i in range(3)]
        assert [round(means[0], 2), round(means[1], 2), round(means[2], 1)] == list(paper.TABLE1_MEAN[name])
    assert paper.TABLE2["DPA-FTG"] == paper.TABLE3["DPA-FTG"]
    assert paper.TABLE2["DPA-FTG"][1] == 100.0 * sum(v[1] >= 2 for v in paper.TABLE1["DPA-FTG"].values()) / 15
    assert paper.TABLE2["RDP"][1] == pytest.approx(100.0 * sum(v[1] >= 2 for v in paper.TABLE1["RDP"].values())
                                                   / 15, abs=0.05)
    for name, (succ, _unsafe, _abort) in paper.TABLE5.items():
        hexagon, triangle = paper.TABLE4[name]["hexagon"], paper.TABLE4[name]["triangle"]
        assert succ == round((hexagon[1] + triangle[1]) / 100 * 5)
        assert sum(paper.TABLE5[name]) == 10


def test_an_entry_without_trials_reads_na():
    protocol = parse_protocol(PROTOCOL)
    t = build_tables(in_dist("DPA-FTG", OURS), protocol)
    rdp = by_name(t["method_comparison"], "RDP")
    assert rdp["trials"] == 0 and rdp["success_pct"] is None and rdp["mean_peak_force_n"] is None
    assert all(line["rival"] is None for line in t["per_trial"]["rows"])
    md = render_markdown(t, refs={}, cell="c", quick=True)
    assert "| RDP | 0 | NA | 100.0 | NA | 33.3 | NA | 1.33 | NA | 0.89 | NA | 44.7 |" in md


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


def test_a_workpiece_files_reference_time_is_found_by_its_stem():
    """A shape given as a workpiece file takes ``reference_times`` by its path or by the file's stem: with
    every shape covered no reference run is added, and the tables' T_ref is the figure given, not a mean of
    the expert's own times."""
    text = ("in_distribution: {shapes: [square], trials_per_shape: 1}\n"
            "zero_shot: {shapes: [configs/workpieces/triangle_edge_aligned.yaml], trials_per_shape: 2}\n"
            "methods: {DPA-FTG: runs/d}\n")
    shape = "configs/workpieces/triangle_edge_aligned.yaml"
    by_stem = parse_protocol(text + "reference_times: {square: 18.0, triangle_edge_aligned: 16.0}\n")
    assert by_stem.reference_time_of(shape) == 16.0
    assert all(t.entry == "DPA-FTG" for t in by_stem.trials())  # no reference run needed
    rows = [row("DPA-FTG", "zero_shot", "triangle", 0, quality=3, peak=10, speed=1.0)]
    rows[0]["shape"] = shape
    assert reference_times(rows, by_stem)[shape] == 16.0
    by_path = parse_protocol(text + f"reference_times: {{square: 18.0, {shape}: 17.0}}\n")
    assert by_path.reference_time_of(shape) == 17.0
    missing = parse_protocol(text + "reference_times: {square: 18.0, triangle: 16.0}\n")
    assert missing.reference_time_of(shape) is None  # the built-in triangle's figure is not the file's
    assert any(t.entry == "reference:expert" and t.shape == shape for t in missing.trials())


def test_bad_protocols_are_refused_with_their_line():
    with pytest.raises(ConfigError, match=r"<string>:2: .*rival 'X' is not one of the methods"):
        parse_protocol("methods: {A: expert}\nrival: X\n")
    with pytest.raises(ConfigError, match="trials_per_shape"):
        parse_protocol("methods: {A: expert}\nzero_shot: {shapes: [hexagon], trials_per_shape: 0}\n")
    with pytest.raises(ConfigError, match="methods"):
        parse_protocol("name: empty\n")


def test_the_shipped_protocols_are_valid_and_follow_the_issue():
    """paper.yaml: the paper's entries with issue 11's trial counts (>= 7 per training shape, >= 20 per unseen
    shape for DPA-FTG and RDP, >= 10 for the rest, every entry zero-shot), seeds paired across entries."""
    paper = load_protocol("configs/eval/paper.yaml")
    assert list(paper.methods) == ["DPA-FTG", "RDP", "DP w/ Force", "DP-Vanilla", "BC"]
    assert len(paper.ablations) == 4 and (paper.ours_name, paper.rival_name) == ("DPA-FTG", "RDP")
    trials = paper.trials()
    count = {}
    for t in trials:
        count[(t.entry, t.set, t.shape)] = count.get((t.entry, t.set, t.shape), 0) + 1
    for entry in paper.entries:
        for shape in ("square", "circle", "octagon"):
            assert count[(entry, "in_distribution", shape)] >= 7, entry
        assert sum(count[(entry, "in_distribution", s)] for s in ("square", "circle", "octagon")) >= 21
        for shape in ("hexagon", "triangle"):
            assert count[(entry, "zero_shot", shape)] >= (20 if entry in ("DPA-FTG", "RDP") else 10), (entry, shape)
    # paired: trial i on a shape has one seed, whatever the entry; more trials only add seeds
    seeds: dict[tuple[str, str], dict[str, list[int]]] = {}
    for t in trials:
        seeds.setdefault((t.set, t.shape), {}).setdefault(t.entry, []).append(t.seed)
    for (_, shape), per_entry in seeds.items():
        longest = max(per_entry.values(), key=len)
        assert longest == [paper.seed_of(shape, i) for i in range(len(longest))]
        for entry_seeds in per_entry.values():
            assert entry_seeds == longest[:len(entry_seeds)]
    assert len(trials) == 9 * 21 + 2 * 40 + 7 * 20 + 21 + 20  # entries, and the expert as the speed reference
    quick = paper.trials(quick=True)
    assert {(t.set, t.shape) for t in quick} == {("in_distribution", "square"), ("zero_shot", "hexagon")}
    assert len(quick) == 10 * 2  # one trial per shape: the --quick smoke run
    expert = load_protocol("configs/eval/expert.yaml")
    assert expert.reference_entry_name() is None and len(expert.trials()) == 21 + 20


def test_entry_trials_must_name_entries():
    with pytest.raises(ConfigError, match=r"entry_trials names \['Ghost'\]"):
        parse_protocol("methods: {A: expert}\nzero_shot: {shapes: [hexagon], entry_trials: {Ghost: 20}}\n")
    with pytest.raises(ConfigError, match="at least 1"):
        parse_protocol("methods: {A: expert}\nzero_shot: {shapes: [hexagon], entry_trials: {A: 0}}\n")
    p = parse_protocol("methods: {A: expert, B: expert}\nzero_shot: {shapes: [hexagon], trials_per_shape: 2, "
                       "entry_trials: {A: 4}}\n")
    zs = [t for t in p.trials() if t.set == "zero_shot"]
    assert [t.seed for t in zs if t.entry == "A"] == [p.seed_of("hexagon", i) for i in range(4)]
    assert [t.seed for t in zs if t.entry == "B"] == [p.seed_of("hexagon", i) for i in range(2)]
