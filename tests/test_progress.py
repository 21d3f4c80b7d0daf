"""The progress display (``porisph_jax.progress``): a bar on a terminal, lines in a log."""

import io

from porisph_jax.progress import LOG_PERCENT, Progress


class Terminal(io.StringIO):
    def isatty(self):
        return True


def _run(stream, t_end=1.0, chunks=200):
    shown = Progress(stream)
    for k in range(1, chunks + 1):
        shown.update(k * t_end / chunks, t_end, f"[{k}/{chunks} steps]")
    shown.close()
    return stream.getvalue()


def test_a_log_gets_one_whole_line_per_step_of_LOG_PERCENT():
    text = _run(io.StringIO())
    lines = text.splitlines()
    assert "\r" not in text and text.endswith("\n")
    assert len(lines) == 100 // LOG_PERCENT + 1  # the first chunk, then every LOG_PERCENT
    assert lines[0].split() == ["0%", "t", "=", "0.0050", "s", "[1/200", "steps]"]
    k = 2 * LOG_PERCENT  # 200 chunks: 2 per percent
    assert lines[1].split() == [f"{LOG_PERCENT}%", "t", "=", f"{k / 200:.4f}", "s"] + [
        f"[{k}/200",
        "steps]",
    ]
    assert lines[-1].startswith("  100%  t = 1.0000 s")


def test_a_terminal_gets_a_bar_redrawn_in_place():
    text = _run(Terminal(), chunks=4)
    frames = text.split("\r")[1:]
    assert len(frames) == 4 and text.endswith("\n") and text.count("\n") == 1
    assert frames[1].startswith("  [" + "#" * 12 + "." * 12 + "]  50%  t = 0.5000 s")
    assert frames[-1].startswith("  [" + "#" * 24 + "] 100%")


def test_an_adaptive_run_past_its_step_estimate_logs_no_more_lines():
    stream = io.StringIO()
    shown = Progress(stream)
    for t in (0.5, 0.9, 1.0, 1.0, 1.0):
        shown.update(t, 1.0, "")
    assert len(stream.getvalue().splitlines()) == 3
