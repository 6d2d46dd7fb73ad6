"""``dpaftg bench baselines``: the default-size policies for the simulated cell plan and act through the same
calls as the runtime, and the figures come out as JSON."""

from __future__ import annotations

import json

from dpaftg_ctrl.cli import main


def test_bench_baselines_prints_and_writes_figures(tmp_path, capsys):
    out = tmp_path / "b.json"
    assert main(["bench", "baselines", "--policy", "rdp", "--policy", "bc", "--plans", "1", "--ticks", "5",
                 "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "rdp" in text and "bc" in text
    res = json.loads(out.read_text())
    rdp, bc = res["policies"]["rdp"], res["policies"]["bc"]
    assert rdp["act_hz"] == 20.0 and bc["act_hz"] == 60.0
    assert rdp["payload_shape"] == [6, 8]  # 24 control steps / 4, latent 8 (the default config)
    assert bc["payload_shape"] == [4 * 64] and len(bc["cameras"]) == 4  # the sim cell's four cameras
    for r in (rdp, bc):
        assert r["plan_ms"]["median"] > 0 and r["act_us"]["median"] > 0 and r["parameters"] > 0
