"""experiments/attitude.py: its metrics on hand-made data, and a tiny end-to-end reproduction."""

from __future__ import annotations

import numpy as np
import pytest

from experiments import attitude
from experiments.runner import run_paper


def test_steady_state_error_is_mean_abs_angle_over_last_two_seconds():
    # 100 steps of 0.1 s: a decaying transient, then the last 20 steps alternate +-0.3 / 0.1.
    theta = np.concatenate([np.linspace(-17.8, -1.0, 80), np.tile([0.3, -0.1], 10)])
    assert attitude.steady_state_error(theta) == pytest.approx(0.2, abs=1e-12)
    # Several responses at once; a shorter window sees only the tail.
    both = np.stack([theta, np.full(100, -0.5)])
    np.testing.assert_allclose(attitude.steady_state_error(both), [0.2, 0.5], atol=1e-12)
    assert attitude.steady_state_error(theta, window_s=0.2) == pytest.approx(0.2, abs=1e-12)
    with pytest.raises(ValueError, match="window"):
        attitude.steady_state_error(theta[:10])


def test_episodes_to_converge_is_first_episode_the_average_stays_above():
    # 20-episode moving average of -1000 then -100: it first reaches -200 when at most
    # 2 of the last 20 episodes are -1000, i.e. at episode 50 + 18 = 68 (1-based).
    returns = [-1000.0] * 50 + [-100.0] * 50
    assert attitude.episodes_to_converge(returns) == 68
    assert attitude.episodes_to_converge([-100.0] * 30) == 1
    # A relapse below -200 after converging moves the episode later; ending below is None.
    relapse = returns + [-2000.0] * 3 + [-100.0] * 40
    assert attitude.episodes_to_converge(relapse) > 100
    assert attitude.episodes_to_converge([-100.0] * 30 + [-1000.0] * 5) is None


def test_pd_closed_loop_removes_the_offset():
    out = attitude.closed_loop(
        attitude.pd_policy(10.0, 5.0), np.array([-17.8, 10.0]), {}, from_state=True
    )
    assert out["theta_deg"].shape == (2, attitude.EPISODE_STEPS)
    assert np.all(attitude.steady_state_error(out["theta_deg"]) < 0.5)
    assert np.all(np.abs(out["torque"]) <= 1.0 + 1e-12)


def test_tiny_run_writes_report_figures_and_tables(tmp_path, monkeypatch):
    # Test-only budget: 12 episodes per TD3 run (2 past the 10-episode warm-up), 5 angles.
    monkeypatch.setenv("RLCORE_ATTITUDE_BUDGET", "12")
    monkeypatch.setenv("RLCORE_ATTITUDE_EVAL", "5")
    summary = run_paper("attitude", out_dir=tmp_path, quick=True, workers=1, progress=False)
    assert summary.ok, summary.failed
    paper_dir = tmp_path / "attitude"
    report = (paper_dir / "report.md").read_text()
    assert "QUICK RUN" in report
    for name in ("fig4_training", "fig5_response", "fig5_response_failure", "ss_error_hist"):
        assert (paper_dir / "figures" / f"{name}.png").stat().st_size > 0, name
        assert f"figures/{name}.png" in report
    for name in ("budget", "nominal", "failure"):
        assert (paper_dir / "tables" / f"{name}.csv").exists(), name
    run = paper_dir / "runs-quick" / "paper-s0"
    assert (run / "agent.pt").exists() and (run / "episodes.csv").exists()
    assert "episodes to converge" in report and "SS error" in report


def test_default_budget_and_full_override(monkeypatch):
    monkeypatch.delenv("RLCORE_ATTITUDE_BUDGET", raising=False)
    specs = attitude.runs(quick=False, seeds=attitude.DEFAULT_SEEDS)
    by_id = {s.run_id: s for s in specs}
    # Table I at the paper's 900 episodes (2 seeds); 292,000 TD3 steps in all.
    assert [by_id[f"paper-s{i}"].budget for i in range(2)] == [900, 900]
    assert "paper-s2" not in by_id
    assert sum(s.budget for s in specs) * attitude.EPISODE_STEPS == 292_000
    assert by_id["paper-s0"].config["action_noise"] == 0.2
    assert by_id["paper-s0"].config["target_policy_noise"] == 0.2
    # The spec a stored run was made from: any extra field would make it stale on resume.
    assert dict(by_id["paper-s0"].params) == {"variant": "paper", "eval_angles": 100}
    assert by_id["pd-failure-s0"].budget == 0 and by_id["pd-failure-s0"].budget_unit == "episodes"
    assert by_id["strong-failure-s2"].env_kwargs == {
        "obs_scale": [5.0, 5.0],
        "actuator_failure": True,
    }
    monkeypatch.setenv("RLCORE_ATTITUDE_BUDGET", "full")
    full = [s for s in attitude.runs(quick=False, seeds=5) if s.algorithm == "TD3"]
    assert len(full) == 20 and {s.budget for s in full} == {900}
    assert len([s for s in attitude.runs(quick=False, seeds=5) if s.algorithm == "PD"]) == 2
