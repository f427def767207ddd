"""training.curves: the picture of a run's log.jsonl, and its errors."""
import json

import pytest

from training import curves

PNG = b"\x89PNG\r\n\x1a\n"


def _log(path, steps=40, torn_tail=False):
    lines = [{"event": "start", "step": 0}]
    for step in range(1, steps + 1):
        lines.append({"event": "train", "step": step, "loss": 2.0 / step, "lr": 1e-3,
                      "samples_per_s": 100.0 + step})
        if step % 10 == 0:
            lines.append({"event": "val", "step": step, "val_loss": 1.5 / step, "val_acc": 0.5})
        if step == 20:
            lines.append({"event": "start", "step": 20})  # a resumption
    text = "".join(json.dumps(r) + "\n" for r in lines)
    path.write_text(text + ('{"event": "train", "st' if torn_tail else ""))
    return path


def test_read_log_groups_events_and_skips_a_torn_last_line(tmp_path):
    events = curves.read_log(_log(tmp_path / "log.jsonl", torn_tail=True))
    assert len(events["train"]) == 40 and len(events["val"]) == 4
    assert [r["step"] for r in events["start"]] == [0, 20]


def test_a_bad_line_inside_the_log_is_named(tmp_path):
    path = _log(tmp_path / "log.jsonl")
    lines = path.read_text().splitlines()
    lines[3] = "not json"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=r"log.jsonl:4: not a JSON record"):
        curves.read_log(path)


def test_cli_draws_the_run_with_selection_draw_results(tmp_path, capsys):
    log = _log(tmp_path / "log.jsonl")
    evaluation = tmp_path / "eval.json"
    evaluation.write_text(json.dumps({"rows": [{"map": "maze:21x21", "agents": 32, "instances": 8,
                                                "model": {"CSR": 0.25, "ISR": 0.8}}]}))
    assert curves.main([str(log), "--evaluation", f"30:{evaluation}"]) == 0
    assert (tmp_path / "curves.png").read_bytes()[:8] == PNG
    assert curves.read_evaluation(f"30:{evaluation}") == (
        30, {"CSR": 0.25, "ISR": 0.8, "label": "maze:21x21, 32 agents, 8 instances"})


@pytest.mark.parametrize("spec, message", [("eval.json", "STEP:FILE"),
                                           ("x:eval.json", "STEP:FILE"),
                                           ("3:missing.json", "not a `mapf-gpt evaluate --json`")])
def test_bad_evaluation_specs_are_clear_errors(tmp_path, capsys, spec, message):
    log = _log(tmp_path / "log.jsonl")
    assert curves.main([str(log), "--evaluation", spec]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "curves.png").exists()


def test_a_log_without_losses_is_refused(tmp_path, capsys):
    path = tmp_path / "log.jsonl"
    path.write_text(json.dumps({"event": "start", "step": 0}) + "\n")
    assert curves.main([str(path)]) == 2
    assert "no training or validation records" in capsys.readouterr().err


def test_evaluations_on_different_settings_are_refused(tmp_path, capsys):
    log = _log(tmp_path / "log.jsonl")
    specs = []
    for step, agents in ((10, 32), (20, 48)):
        path = tmp_path / f"eval{step}.json"
        path.write_text(json.dumps({"rows": [{"map": "maze:21x21", "agents": agents,
                                              "instances": 8, "model": {"CSR": 0.1, "ISR": 0.5}}]}))
        specs += ["--evaluation", f"{step}:{path}"]
    assert curves.main([str(log), *specs]) == 2
    assert "different settings" in capsys.readouterr().err
