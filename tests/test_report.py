"""The results report, rebuilt from a tiny fake results folder written by the real RunLog."""

import csv
import datetime
import json

import numpy as np
import pytest

from laifo_jax import experts, report
from laifo_jax.config import Config
from laifo_jax.loop import RunLog
from laifo_jax.policy import load_policy
from laifo_jax.provenance import cpu_identity, device_description


def fake_run(root, name, task, algo, returns_per_lane, lane_info=None, frames=1000, **config):
    cfg = Config.for_task(task, algo=algo, num_train_frames=frames, **config)
    lane_info = lane_info or [{"seed": i} for i in range(len(returns_per_lane))]
    log = RunLog(str(root / name), cfg, lane_info, "python train.py ...")
    curves = np.asarray(returns_per_lane, float)  # [lanes, evals]
    for i in range(curves.shape[1]):
        log.write(frame=i * 500, elapsed=i * 60.0, fps=8.3, eval_returns=curves[:, i:i + 1], summary={},
                  metric_names=[])
    log.close()


def test_report_groups_lanes_and_compares_with_the_paper(tmp_path, monkeypatch):
    monkeypatch.setattr(experts, "SHIPPED_DIR", tmp_path / "no_experts")  # normalise by the paper's 881
    fake_run(tmp_path, "a", "cartpole_swingup", "laifo", [[0, 700, 860], [0, 500, 880]])
    fake_run(tmp_path, "b", "cartpole_swingup", "laifo", [[0, 100, 400]])  # a third seed, another run
    fake_run(tmp_path, "c", "cartpole_swingup", "lail", [[0, 300, 500]], frames=3000)  # cut short
    fake_run(tmp_path, "d", "cup_catch", "laifo", [[0, 900, 950], [0, 10, 20]],
             lane_info=[{"seed": 0, "grad_penalty": 10.0}, {"seed": 0, "grad_penalty": 0.0}], observation="states",
             augment=False, frame_stack=1)
    (tmp_path / "plots").mkdir()
    (tmp_path / "plots" / "walker_run.png").write_bytes(b"a figure of runs since removed")
    (tmp_path / "plots" / "sketch.png").write_bytes(b"the user's own")
    body = report.build(str(tmp_path))
    rows = {tuple(c.strip() for c in line.split("|")[1:3]): line for line in body.splitlines() if line.startswith("| c")}
    laifo = rows[("cartpole_swingup", "laifo")]
    final = np.array([860, 880, 400])
    # a row with a paper value is measured against the paper's budget (1M), whatever --frames said
    assert (f"| 3 | 1,000 of 1,000,000 (cut short) | {final.mean():.0f} +- {final.std():.0f} | 873 +- 3.6 "
            "| table_V-IfO |") in laifo
    # vs paper in paper stds; normalised by the paper's 881 (the fixture ships no cartpole expert)
    assert f"| table_V-IfO | {(final.mean() - 873) / 3.6:+.1f} | {final.mean() / 881:.2f} |" in laifo
    # 75% of 881 = 660.75: lane 1 at frame 500 (1 min), lane 2 at frame 1000 (2 min), lane 3 never; the
    # fake runs all ran at once, run a's two lanes in one process and b's one in another, so the wall-clock
    # says which lanes it is of
    assert ("| 750 (2/3 lanes) | 1.5 (2 lanes a process, beside dacfo, dacfo_no_gp, laifo, lail: 2/2 lanes) |"
            in laifo)
    assert "1,000 of 1,000,000 (cut short)" in rows[("cartpole_swingup", "lail")]
    assert "not reached" in rows[("cartpole_swingup", "lail")]
    assert "971 +- 3.9" in rows[("cup_catch", "dacfo")] and "859 +- 143" in rows[("cup_catch", "dacfo_no_gp")]
    # a figure per task and observation: cup_catch's only run is on states
    assert sorted(p.name for p in (tmp_path / "plots").iterdir()) == [
        "cartpole_swingup.png", "cup_catch_states.png", "sketch.png"]
    assert (tmp_path / "plots" / "cartpole_swingup.png").stat().st_size > 1000
    assert "![cup_catch_states](plots/cup_catch_states.png)" in body
    assert "- `a`: `python train.py ...`" in body  # each run with its command
    assert (tmp_path / "README.md").read_text() == body


def test_a_row_without_a_paper_value_falls_short_of_its_own_budget(tmp_path):
    fake_run(tmp_path, "e", "cartpole_swingup", "rl", [[0, 100, 200]], frames=3000, observation="states",
             augment=False, frame_stack=1)
    fake_run(tmp_path, "f", "walker_walk", "rl", [[0, 100, 200]], observation="states", augment=False,
             frame_stack=1)
    rows = {line.split("|")[1].strip(): line for line in report.build(str(tmp_path)).splitlines()
            if "| expert |" in line}
    assert "| 1,000 of 3,000 (cut short) |" in rows["cartpole_swingup"]
    assert "| 1,000 |" in rows["walker_walk"]  # the state expert's whole budget: 1,000 frames


def test_report_lists_a_resumed_runs_commands_and_each_card_it_ran_on(tmp_path):
    fake_run(tmp_path, "a", "cartpole_swingup", "laifo", [[0, 700]])
    path = tmp_path / "a" / "config.json"
    saved = json.loads(path.read_text())
    path.write_text(json.dumps({**saved, "device": "GPU: NVIDIA H200"}))  # started on another machine
    cfg = Config.for_task("cartpole_swingup", algo="laifo", num_train_frames=1000)
    log = RunLog(str(tmp_path / "a"), cfg, [{"seed": 0}], "python train.py --resume a", resume=True)
    log.keep_until(500)  # what train.py's --resume does here
    log.close()
    resumes = json.loads(path.read_text())["resumes"]
    assert [(r["frame"], r["device"], r["cpu"]) for r in resumes] == [(500, device_description(), cpu_identity())]
    body = report.build(str(tmp_path))
    assert "- `a`: `python train.py ...`; `# resumed from frame 500: python train.py --resume a`\n" in body
    assert f"| GPU: NVIDIA H200 + {device_description()} |" in body


def test_eval_action_at_bound_is_a_column_of_new_runs_and_a_resumed_older_run_keeps_its_own(tmp_path):
    cfg = Config.for_task("cartpole_swingup", algo="laifo", num_train_frames=1000)
    write = dict(elapsed=60.0, fps=8.3, eval_returns=np.asarray([[900.0]]), summary={}, metric_names=[],
                 action_at_bound=np.asarray([0.25]))
    log = RunLog(str(tmp_path / "new"), cfg, [{"seed": 0}], "python train.py ...")
    log.write(frame=0, **write)
    log.close()
    with open(tmp_path / "new" / "metrics.csv", newline="") as f:
        assert [r["eval_action_at_bound"] for r in csv.DictReader(f)] == ["0.25"]
    fake_run(tmp_path, "old", "cartpole_swingup", "laifo", [[0, 700]])  # written before the column existed
    log = RunLog(str(tmp_path / "old"), cfg, [{"seed": 0}], "python train.py --resume old", resume=True)
    log.keep_until(500)
    log.write(frame=1000, **write)
    log.close()
    with open(tmp_path / "old" / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [(r["frame"], r["eval_return"]) for r in rows] == [("0", "0.0"), ("500", "700.0"), ("1000", "900.0")]
    assert "eval_action_at_bound" not in rows[0]


def test_report_normalises_by_the_shipped_experts_measured_return(tmp_path):
    fake_run(tmp_path, "a", "cartpole_swingup", "laifo", [[0, 700]])
    shipped = load_policy(experts.shipped_policy_path("cartpole_swingup")).meta["expert_return_mean"]
    assert report.expert_return("cartpole_swingup") == shipped
    fake_run(tmp_path, "e", "cartpole_swingup", "rl", [[0, 440.5]], observation="states", augment=False, frame_stack=1)
    rows = {line.split("|")[2].strip(): line for line in report.build(str(tmp_path)).splitlines()
            if line.startswith("| cartpole_swingup |")}
    assert f"| {700 / shipped:.2f} |" in rows["laifo"]
    assert "| 0.50 |" in rows["expert"]  # an expert against the paper's 881, not against the shipped one


def test_report_shows_the_range_of_frames_where_runs_stopped_apart(tmp_path):
    fake_run(tmp_path, "a", "cup_catch", "lail", [[0, 300, 900, 950]], frames=4000, observation="states",
             augment=False, frame_stack=1)
    fake_run(tmp_path, "b", "cup_catch", "lail", [[0, 500]], lane_info=[{"seed": 1}], frames=4000,
             observation="states", augment=False, frame_stack=1)
    row, = (line for line in report.build(str(tmp_path)).splitlines() if line.startswith("| cup_catch | dac |"))
    assert "| 2 | 500-1,500 of 1,000,000 (cut short) | 725 +- 225 |" in row  # each lane at its own last evaluation
    lanes = report.read_run(str(tmp_path / "a")) + report.read_run(str(tmp_path / "b"))
    (tail_frames, tail_returns), = report._tails(lanes, "frames")  # the plot draws seed 0 past seed 1's end
    np.testing.assert_array_equal(tail_frames, [500, 1000, 1500])
    np.testing.assert_array_equal(tail_returns, [300, 900, 950])


def test_report_keeps_lanes_of_different_cards_apart(tmp_path):
    fake_run(tmp_path, "cpu", "cartpole_swingup", "lail", [[0, 300]], observation="states", augment=False, frame_stack=1)
    fake_run(tmp_path, "gpu", "cartpole_swingup", "lail", [[0, 700], [0, 800]], observation="states", augment=False,
             frame_stack=1)
    path = tmp_path / "gpu" / "config.json"
    run = json.loads(path.read_text())
    path.write_text(json.dumps({**run, "device": "GPU: NVIDIA H200"}))
    rows = [line for line in report.build(str(tmp_path)).splitlines() if line.startswith("| cartpole_swingup | dac |")]
    assert len(rows) == 2
    gpu, = (r for r in rows if "GPU: NVIDIA H200" in r)
    cpu, = (r for r in rows if r is not gpu)
    assert "| 2 | 500 of 1,000,000 (cut short) | 750 +- 50.0 |" in gpu and "| 1 | 500 of 1,000,000 (cut short) | 300 +- 0.0 |" in cpu


def test_report_keeps_lanes_of_different_hyperparameters_apart(tmp_path):
    # two runs at lr 1e-4 (seeds 0 and 1, evaluated over different episode counts: still one setting),
    # one at 3e-4, and one run sweeping lr over its two lanes
    states = dict(observation="states", augment=False, frame_stack=1)
    fake_run(tmp_path, "a", "hopper_stand", "rl", [[0, 100]], lr=1e-4, **states)
    fake_run(tmp_path, "b", "hopper_stand", "rl", [[0, 300]], lane_info=[{"seed": 1}], lr=1e-4,
             num_eval_episodes=20, **states)
    fake_run(tmp_path, "c", "hopper_stand", "rl", [[0, 900]], lr=3e-4, **states)
    fake_run(tmp_path, "sweep", "hopper_stand", "rl", [[0, 50], [0, 700]],
             lane_info=[{"seed": 0, "lr": 1e-4}, {"seed": 0, "lr": 3e-4}], **states)
    rows = {line.split("|")[3].strip(): line for line in report.build(str(tmp_path)).splitlines()
            if line.startswith("| hopper_stand | expert |")}
    assert sorted(rows) == ["lr=0.0001", "lr=0.0003"]
    assert "| 3 | 500 of 1,000 (cut short) | 150 +- 108 |" in rows["lr=0.0001"]  # 100, 300, 50
    assert "| 2 | 500 of 1,000 (cut short) | 800 +- 100 |" in rows["lr=0.0003"]  # 900, 700
    # one setting throughout: no split, and no setting named
    fake_run(tmp_path / "one", "a", "hopper_stand", "rl", [[0, 100], [0, 300]], **states)
    row, = (line for line in report.build(str(tmp_path / "one")).splitlines() if line.startswith("| hopper_stand |"))
    assert row.startswith("| hopper_stand | expert | - | 2 |")


def test_report_keeps_ppo_experts_apart_from_ddpg_ones(tmp_path):
    states = dict(observation="states", augment=False, frame_stack=1)
    fake_run(tmp_path, "ddpg", "hopper_stand", "rl", [[0, 100]], **states)
    fake_run(tmp_path, "ppo", "hopper_stand", "rl", [[0, 600]], **states)
    path = tmp_path / "ppo" / "config.json"  # what laifo_jax.ppo's RunLog records
    path.write_text(json.dumps({**json.loads(path.read_text()), "run_options": {"trainer": "ppo"}}))
    rows = {line.split("|")[3].strip(): line for line in report.build(str(tmp_path)).splitlines()
            if line.startswith("| hopper_stand | expert |")}
    assert sorted(rows) == ["trainer=ddpg", "trainer=ppo"]
    assert "| 600 +- 0.0 |" in rows["trainer=ppo"] and "| 100 +- 0.0 |" in rows["trainer=ddpg"]


def test_report_names_the_setting_of_a_run_alone_on_its_card(tmp_path):
    # one run per card, at different learning rates: rows apart by card, and each names its lr
    states = dict(observation="states", augment=False, frame_stack=1)
    fake_run(tmp_path, "cpu", "hopper_stand", "rl", [[0, 100]], lr=1e-4, **states)
    fake_run(tmp_path, "gpu", "hopper_stand", "rl", [[0, 900]], lr=3e-4, **states)
    path = tmp_path / "gpu" / "config.json"
    path.write_text(json.dumps({**json.loads(path.read_text()), "device": "GPU: NVIDIA H200"}))
    rows = {line.split("|")[3].strip(): line for line in report.build(str(tmp_path)).splitlines()
            if line.startswith("| hopper_stand | expert |")}
    assert sorted(rows) == ["lr=0.0001", "lr=0.0003"]
    assert "GPU: NVIDIA H200" in rows["lr=0.0003"] and "GPU" not in rows["lr=0.0001"]


def test_report_reads_a_field_an_older_config_lacks_as_its_default(tmp_path):
    # an old run written before configs recorded `physics` (it ran MJX-Warp, the default), a new one
    # with it spelled out, and one with jax physics: two settings, not one pooled row
    states = dict(observation="states", augment=False, frame_stack=1)
    fake_run(tmp_path, "old", "hopper_stand", "rl", [[0, 100]], **states)
    path = tmp_path / "old" / "config.json"
    run = json.loads(path.read_text())
    del run["config"]["physics"]
    path.write_text(json.dumps(run))
    fake_run(tmp_path, "warp", "hopper_stand", "rl", [[0, 300]], lane_info=[{"seed": 1}], physics="warp", **states)
    fake_run(tmp_path, "jax", "hopper_stand", "rl", [[0, 900]], physics="jax", **states)
    rows = {line.split("|")[3].strip(): line for line in report.build(str(tmp_path)).splitlines()
            if line.startswith("| hopper_stand | expert |")}
    assert sorted(rows) == ["physics=jax", "physics=warp"]
    assert "| 2 | 500 of 1,000 (cut short) | 200 +- 100 |" in rows["physics=warp"]


def test_report_names_what_a_row_ran_unlike_the_paper(tmp_path):
    states = dict(observation="states", augment=False, frame_stack=1)
    fake_run(tmp_path, "small", "walker_walk", "lail", [[0, 300]], hidden_dim=256, num_worlds=2, **states)
    fake_run(tmp_path, "paper", "walker_walk", "laifo", [[0, 300]])  # walker: n_step 1, batch 512, as in the paper
    fake_run(tmp_path, "bc", "walker_walk", "bc", [[0, 300]], replay_capacity=1000, lr=3e-4)  # BC reads no replay
    fake_run(tmp_path, "expert", "walker_walk", "rl", [[0, 300]], hidden_dim=256, **states)
    last = {line.split("|")[2].strip(): line.split("|")[-2].strip() for line in report.build(str(tmp_path)).splitlines()
            if line.startswith("| walker_walk |")}
    assert last == {"dac": "hidden_dim 256 (paper 1024), num_worlds 2 (paper 1)", "laifo": "-",
                    "bc": "lr 0.0003 (paper 0.0001)", "expert": "n/a"}


def start_later(root, name, **delta):
    """Run `name`'s start moved by a timedelta: fake runs all start now, side by side."""
    path = root / name / "config.json"
    run = json.loads(path.read_text())
    started = datetime.datetime.fromisoformat(run["started"]) + datetime.timedelta(**delta)
    path.write_text(json.dumps({**run, "started": started.isoformat(timespec="seconds")}))


def ratio_rows(body, task):
    section = body[body.index("## Wall-clock to 75%"):body.index("## Coverage")]
    return [line for line in section.splitlines() if line.startswith(f"| {task} |")]


def test_report_gives_the_wallclock_ratio_of_laifo_to_patchail(tmp_path, monkeypatch):
    monkeypatch.setattr(experts, "SHIPPED_DIR", tmp_path / "no_experts")  # 75% of the paper's experts
    # evaluations a minute apart: cup_catch (75% of 980 = 735) LAIfO at 1 min, PatchAIL-W at 2, side by
    # side; walker_walk (720) LAIfO at 2 min, PatchAIL-W never in its 3 min, each alone an hour apart;
    # cheetah_run LAIfO alone
    fake_run(tmp_path, "l", "cup_catch", "laifo", [[0, 800, 900]])
    fake_run(tmp_path, "p", "cup_catch", "patchail", [[0, 100, 800, 900, 950]])
    fake_run(tmp_path, "lw", "walker_walk", "laifo", [[0, 100, 900]])
    fake_run(tmp_path, "pw", "walker_walk", "patchail", [[0, 100, 200, 300]], num_worlds=2)
    fake_run(tmp_path, "lc", "cheetah_run", "laifo", [[0, 800]])
    for hours, name in enumerate(("lw", "pw", "lc"), 1):
        start_later(tmp_path, name, hours=hours)
    body = report.build(str(tmp_path))
    rows = ratio_rows(body, "cup_catch")
    assert len(rows) == 1 and "| side by side, 1 lane a process | -, 1/1, 1.0 | -, 1/1, 2.0 | 0.50 | 0.69 | - |" in rows[0]
    # what each side ran unlike the paper, where the two differ
    assert ("| each alone, 1 lane a process | -, 1/1, 2.0 | -, 0/1, not reached | < 0.67 | 0.15 "
            "| LAIfO: -; PatchAIL-W: num_worlds 2 (paper 1) |") in ratio_rows(body, "walker_walk")[0]
    assert ratio_rows(body, "cheetah_run") == []


def test_the_ratio_pairs_the_settings_that_ran_alike(tmp_path, monkeypatch):
    monkeypatch.setattr(experts, "SHIPPED_DIR", tmp_path / "no_experts")  # 75% of the paper's experts
    # one card: LAIfO at 1 world (at 75% in 1 min, a day before) and at 2 (in 2 min), PatchAIL-W at 2 (in 4 min)
    fake_run(tmp_path, "l1", "cup_catch", "laifo", [[0, 800]])
    fake_run(tmp_path, "l2", "cup_catch", "laifo", [[0, 100, 800]], num_worlds=2)
    fake_run(tmp_path, "p2", "cup_catch", "patchail", [[0, 0, 0, 0, 800]], num_worlds=2)
    start_later(tmp_path, "l1", days=-1)
    rows = ratio_rows(report.build(str(tmp_path)), "cup_catch")
    assert len(rows) == 1 and "| side by side, 1 lane a process |" in rows[0] and "| 0.50 |" in rows[0]
    assert rows[0].endswith("| num_worlds 2 (paper 1) |")


def test_lanes_that_ran_unlike_get_a_wallclock_each_and_the_ratio_only_those_alike(tmp_path, monkeypatch):
    monkeypatch.setattr(experts, "SHIPPED_DIR", tmp_path / "no_experts")  # 75% of the paper's experts
    # cup_catch (735): 3 LAIfO lanes in one process beside a LAIL run, at 75% in 2 min; a day later one
    # LAIfO lane alone, in 1 min; a day after that PatchAIL-W alone, one lane, in 4 min
    fake_run(tmp_path, "l3", "cup_catch", "laifo", [[0, 100, 800]] * 3)
    fake_run(tmp_path, "b", "cup_catch", "lail", [[0, 100, 800]] * 3)
    fake_run(tmp_path, "l1", "cup_catch", "laifo", [[0, 800]], lane_info=[{"seed": 3}])
    fake_run(tmp_path, "p", "cup_catch", "patchail", [[0, 0, 0, 0, 800]])
    start_later(tmp_path, "l1", days=1)
    start_later(tmp_path, "p", days=2)
    body = report.build(str(tmp_path))
    laifo_row = next(line for line in body.splitlines() if line.startswith("| cup_catch | laifo |"))
    assert ("| 1.0 (1 lane a process, alone: 1/1 lanes); 2.0 (3 lanes a process, beside lail: 3/3 lanes) |"
            in laifo_row)
    rows = ratio_rows(body, "cup_catch")
    assert len(rows) == 1 and "| each alone, 1 lane a process | -, 1/1, 1.0 | -, 1/1, 4.0 | 0.25 |" in rows[0]


def test_the_ratio_names_how_each_side_ran_where_none_ran_alike(tmp_path, monkeypatch):
    monkeypatch.setattr(experts, "SHIPPED_DIR", tmp_path / "no_experts")  # 75% of the paper's experts
    fake_run(tmp_path, "l", "cup_catch", "laifo", [[0, 800]])
    fake_run(tmp_path, "p", "cup_catch", "patchail", [[0, 0, 800]] * 2)
    start_later(tmp_path, "p", days=1)
    rows = ratio_rows(report.build(str(tmp_path)), "cup_catch")
    assert len(rows) == 1
    assert "| LAIfO: 1 lane a process, alone; PatchAIL-W: 2 lanes a process, alone | -, 1/1, 1.0 | -, 2/2, 2.0 | 0.50 |" in rows[0]


def test_report_counts_bc_in_gradient_steps(tmp_path):
    fake_run(tmp_path, "bc", "cup_catch", "bc", [[0, 500, 900]], bc_steps=1000)  # evaluated at steps 0, 500, 1000
    row, = (line for line in report.build(str(tmp_path)).splitlines() if line.startswith("| cup_catch | bc |"))
    assert "| 1 | 1,000 of 10,000 (cut short) gradient steps | 900 +- 0.0 |" in row  # the paper: 1e4 steps


def test_report_counts_bc_on_states_in_gradient_steps_with_no_paper_value(tmp_path):
    # --algo bc_states is an ablation: its own row, in steps, never against the paper's pixel BC
    fake_run(tmp_path, "bc", "cup_catch", "bc", [[0, 500, 900]], bc_steps=1000, observation="states",
             augment=False, frame_stack=1)
    row, = (line for line in report.build(str(tmp_path)).splitlines() if line.startswith("| cup_catch | bc"))
    assert row.startswith("| cup_catch | bc_states | - | 1 | 1,000 gradient steps | 900 +- 0.0 | - | - | - |")


def test_report_pools_bc_runs_that_differ_only_where_bc_never_reads(tmp_path):
    # BC has no replay: runs with other replay sizes are seeds of one setting; random shifts are not
    fake_run(tmp_path, "a", "cup_catch", "bc", [[0, 900]], bc_steps=500, replay_capacity=100_000)
    fake_run(tmp_path, "b", "cup_catch", "bc", [[0, 700]], lane_info=[{"seed": 1}], bc_steps=500)
    fake_run(tmp_path, "c", "cup_catch", "bc", [[0, 300]], bc_steps=500, augment=False)
    rows = {line.split("|")[3].strip(): line for line in report.build(str(tmp_path)).splitlines()
            if line.startswith("| cup_catch | bc |")}
    assert sorted(rows) == ["augment=False", "augment=True"]
    assert "| 2 | 500 of 10,000 (cut short) gradient steps | 800 +- 100 |" in rows["augment=True"]
    assert rows["augment=False"].endswith("| augment False (paper True) |")


def test_report_reads_a_bc_run_from_before_bc_followed_the_reference_as_what_it_ran(tmp_path):
    # its config.json has bc_augment and no actor_target_tau: unshifted, the online actor acting, the NLL
    fake_run(tmp_path, "old", "cup_catch", "bc", [[0, 800]], bc_steps=500)
    path = tmp_path / "old" / "config.json"
    run = json.loads(path.read_text())
    del run["config"]["actor_target_tau"]
    run["config"].update(bc_augment=False, augment=True)
    path.write_text(json.dumps(run))
    row, = (line for line in report.build(str(tmp_path)).splitlines() if line.startswith("| cup_catch | bc |"))
    assert row.endswith("| actor_target_tau 1 (paper 0.01), augment False (paper True), bc_objective nll (paper sample_mse) |")


def test_report_survives_a_row_cut_off_by_a_killed_run(tmp_path):
    fake_run(tmp_path, "a", "walker_walk", "laifo", [[0, 100]])
    with open(tmp_path / "a" / "metrics.csv", "a") as f:
        f.write("1000,0,0,12")  # half a row
    lanes = report.read_run(str(tmp_path / "a"))
    assert len(lanes) == 1 and list(lanes[0].frames) == [0, 500]


def test_report_without_runs_says_what_it_expected(tmp_path):
    with pytest.raises(SystemExit, match="no runs under .*metrics.csv and config.json"):
        report.main([str(tmp_path)])


def test_report_carries_the_hand_written_account_of_gaps(tmp_path):
    fake_run(tmp_path, "a", "cartpole_swingup", "laifo", [[0, 700]])
    assert "## Gaps investigated" not in report.build(str(tmp_path))
    (tmp_path / "gaps.md").write_text("- **cartpole_swingup, laifo**: one seed.\n")
    body = report.build(str(tmp_path))
    assert "## Gaps investigated\n\nFrom `gaps.md` (written by hand, not generated).\n\n" \
           "- **cartpole_swingup, laifo**: one seed.\n\n## Learning curves" in body


@pytest.mark.parametrize("label_chars, columns", [(40, 2), (120, 1), (400, 1)])
def test_plot_legend_lies_inside_the_figure_in_two_columns_where_they_fit(label_chars, columns):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(11, 4))
    for i in range(5):
        ax.plot([0, 1], [i, i], label=f"{i}" + "x" * (label_chars - 1))
    legend_in = report._legend_below(fig, *ax.get_legend_handles_labels())
    legend, = fig.legends
    box = legend.get_window_extent(fig.canvas.get_renderer())
    assert legend._ncols == columns
    assert legend_in == pytest.approx(0.2 * -(-5 // columns))  # the figure grew by the legend's rows
    assert fig.get_figheight() == pytest.approx(4 + legend_in)
    assert 0 <= box.x0 and box.x1 <= fig.bbox.width  # no label cut off at the figure's edges
    plt.close(fig)


def test_coverage_counts_each_pixel_algorithms_lanes_and_how_far_they_got(tmp_path):
    fake_run(tmp_path, "a", "cartpole_swingup", "laifo", [[0, 700, 860], [0, 500, 880]])  # to 1,000 of 1M
    fake_run(tmp_path, "b", "cartpole_swingup", "lail", [[0, 300]])
    fake_run(tmp_path, "c", "cup_catch", "laifo", [[0, 900]])
    fake_run(tmp_path, "d", "cup_catch", "laifo", [[0, 900]], observation="states", augment=False,
             frame_stack=1)  # dacfo: LAIfO on states is no pixel run
    fake_run(tmp_path, "e", "cup_catch", "bc", [[0, 500, 900]], bc_steps=1000)
    fake_run(tmp_path, "f", "cup_catch", "bc", [[0, 500, 900]], lane_info=[{"seed": 1}], bc_steps=1000)
    fake_run(tmp_path, "g", "cartpole_balance", "bc", [[0] * 21], bc_steps=10_000)  # evaluated to step 10,000
    body = report.build(str(tmp_path))
    section = body[body.index("## Coverage of the paper's pixel tables"):body.index("## Learning curves")]
    items = {line.split("**")[1]: line for line in section.splitlines() if line.startswith("- **")}
    rest = "pendulum_swingup, walker_walk, walker_stand, walker_run, hopper_stand, hopper_hop, quadruped_walk, " \
        "quadruped_run, cheetah_run."
    assert items["LAIfO"] == ("- **LAIfO**: 2 of 13 tasks, 0 lanes at the paper's budget: cup_catch 1 lane to 500 of "
                              "1,000,000; cartpole_swingup 2 lanes to 1,000 of 1,000,000. Not run: finger_spin, "
                              "cartpole_balance, " + rest)
    assert items["LAIL"] == ("- **LAIL**: 1 of 13 tasks, 0 lanes at the paper's budget: cartpole_swingup 1 lane to "
                             "500 of 1,000,000. Not run: cup_catch, finger_spin, cartpole_balance, " + rest)
    # BC's budget is the paper's 10,000 gradient steps, not the run's --bc-steps
    assert items["BC"] == ("- **BC**: 2 of 13 tasks, 1 lane at the paper's budget: cup_catch 2 lanes to 1,000 of "
                           "10,000; cartpole_balance 1 lane to 10,000 of 10,000. Not run: finger_spin, "
                           "cartpole_swingup, " + rest)
    assert items["PatchAIL-W"] == ("- **PatchAIL-W**: 0 of 13 tasks, 0 lanes at the paper's budget. Not run: "
                                   "cup_catch, finger_spin, cartpole_swingup, cartpole_balance, " + rest)
    assert "LAIfO and LAIL have both run on 1 of the paper's 13 tasks (cartpole_swingup)." in section
