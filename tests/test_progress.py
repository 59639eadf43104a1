"""Progress bars: drawn on a terminal only, and what they say is the work done."""

import io
import json

from pneuseal_mj import progress
from pneuseal_mj.cli import main


class Terminal(io.StringIO):
    def isatty(self):
        return True


def test_a_bar_on_a_terminal_counts_to_its_total():
    out = Terminal()
    b = progress.bar(10, out, unit="run", desc="sweep")
    b.update(4)
    b.set_postfix_str("1 failed")
    b.update(6)
    b.close()
    text = out.getvalue()
    assert "sweep" in text and "10/10" in text and "1 failed" in text


def test_nothing_is_written_to_a_pipe_or_when_switched_off():
    for stream, enabled in ((io.StringIO(), True), (Terminal(), False)):
        b = progress.bar(10, stream, enabled=enabled)
        b.update(10)
        b.close()
        assert stream.getvalue() == ""


def test_the_sample_bar_follows_the_samples_simulated():
    out = Terminal()
    bar = progress.SampleBar(out)
    for k in (250, 500, 1000):
        bar(k, 1000)
    text = out.getvalue()
    assert "1000/1000" in text and "simulating" in text


def test_a_sweep_on_a_terminal_shows_its_runs_and_failures(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text(
        "[base]\nduration = 0.2\n[grid]\nbeta_bar = [50.0, 250.0]\n"
        "[perturb]\nsamples = 2\nseed = 1\n"
        '"sea.air_mass_front_kg" = { relative = 0.05, distribution = "uniform" }\n'
    )
    from pneuseal_mj.sweep.execute import run_sweep

    log = Terminal()
    assert run_sweep(spec, tmp_path / "out", chunk_size=2, figures=False, log=log) == 4
    text = log.getvalue()
    failed = json.loads((tmp_path / "out" / "sweep.json").read_text())["runs_failed"]
    assert failed > 0  # beta_bar 50 is unstable on this plant: the count is not trivially 0
    assert "4/4" in text and text.rstrip().endswith(f"{failed} failed]")


def test_a_piped_sweep_writes_no_bar(tmp_path, capsys):
    spec = tmp_path / "s.toml"
    spec.write_text("[base]\nduration = 0.2\n[grid]\nbeta_bar = [50.0, 250.0]\n")
    assert main(["sweep", str(spec), "--out", str(tmp_path / "out"), "--no-figures"]) == 0
    err = capsys.readouterr().err
    assert "it/s" not in err and "run/s" not in err and "|" not in err


def test_a_bar_interrupted_while_it_is_drawn_still_ends_its_line(monkeypatch):
    # Ctrl-C can land inside tqdm's constructor, after its first line is written: the bar
    # object never reaches SampleBar, and the message that follows must not join that line.
    import pytest

    out = Terminal()

    def drawn_then_interrupted(total, stream, **kwargs):
        stream.write("\rsimulating:   0%|          | 0/600 [00:00<?, ?sample/s]")
        raise KeyboardInterrupt

    monkeypatch.setattr(progress, "bar", drawn_then_interrupted)
    shown = progress.SampleBar(out)
    with pytest.raises(KeyboardInterrupt):
        shown(0, 600)
    shown.close()
    shown.close()  # idempotent: one line end
    assert out.getvalue().endswith("sample/s]\n") and out.getvalue().count("\n") == 1
