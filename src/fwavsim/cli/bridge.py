"""``fwavsim bridge``: an episode live on ROS 2. The bridge and the ROS 2 extra are
imported when it runs."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.table import Table

from fwavsim.cli.common import console, err_console, fail, sigterm_as_interrupt
from fwavsim.cli.options import ConfigArg, RunDir, finite
from fwavsim.cli.simulate import early_ends, episode_errors, load_with, print_run
from fwavsim.config.schema import EpisodeConfig


def bridge(
    config: ConfigArg = None,
    mode: Annotated[
        str | None, typer.Option(help="paced | fast | lockstep (default: the bridge table's)")
    ] = None,
    input_: Annotated[
        str | None,
        typer.Option("--input", help="none | wingbeat | setpoint: what a ROS node commands"),
    ] = None,
    rtf: Annotated[
        float | None,
        typer.Option("--rtf", callback=finite, help="paced: sim seconds per wall second"),
    ] = None,
    domain_id: Annotated[int | None, typer.Option(help="DDS domain (ROS_DOMAIN_ID)")] = None,
    loopback: Annotated[
        bool | None, typer.Option("--loopback/--no-loopback", help="DDS on 127.0.0.1 only")
    ] = None,
    foxglove: Annotated[
        int | None,
        typer.Option("--foxglove", help="also serve Foxglove on ws://localhost:PORT (0: any)"),
    ] = None,
    out: RunDir = None,
    topics: Annotated[
        bool, typer.Option("--topics", help="print the topic table of CONFIG and exit")
    ] = False,
) -> None:
    """Run CONFIG live on ROS 2: every sensor topic and the ground truth published over
    DDS as the episode runs (docs/ros2.md), commands taken in; the episode's files are
    written as by ``fwavsim run``, plus bridge.json (lateness, command latency, failsafe).

    Exit codes as ``fwavsim run``'s (2 as well where the ROS 2 extra is missing).
    """
    options = {
        "mode": mode,
        "input": input_,
        "real_time_factor": rtf,
        "domain_id": domain_id,
        "loopback": loopback,
        "foxglove_port": foxglove,
    }
    cfg = load_with(config, options, table="bridge")
    if topics:
        _print_topics(cfg)
        return
    try:
        from fwavsim.bridge.live import run_bridge

        if cfg.bridge.foxglove_port is not None:
            import foxglove
    except ImportError as exc:
        fail(f"the ROS 2 bridge needs the 'ros' extra (pip install 'fwavsim[ros]'): {exc}")

    out_dir = out if out is not None else Path("runs") / cfg.name
    b = cfg.bridge
    console.print(
        f"fwavsim bridge: {cfg.name}, {b.mode}, input {b.input}, DDS domain "
        f"{b.domain_id}{' (loopback)' if b.loopback else ''}; Ctrl-C stops"
    )

    def started(bridge) -> None:
        if bridge.view is not None:
            console.print(f"Foxglove: open ws://localhost:{bridge.view.port}")

    try:
        with sigterm_as_interrupt(), episode_errors(cfg, out_dir):
            results = run_bridge(
                cfg,
                out_dir,
                on_start=started,
                notice=lambda text: err_console.print(escape(text), highlight=False),
            )
    except KeyboardInterrupt as exc:  # SIGTERM too (exit 143)
        err_console.print("interrupted: the episode in flight was abandoned", highlight=False)
        raise typer.Exit(code=getattr(exc, "exit_code", 130)) from None
    lines = [_bridge_line(s.index, stats) for s, stats in results]
    summaries = [s for s, _ in results]
    print_run(cfg, out_dir, summaries, [*lines, *early_ends(summaries)])


def _topic_rows(cfg: EpisodeConfig) -> list[tuple[str, str, str, str, str]]:
    """The topics CONFIG publishes and those it takes in: (topic, type, frame, QoS, rate
    [Hz] or "latched" or "in")."""
    from fwavsim.io.ros2.messages import QOS_WORDS, TOPICS, topic_rates, topics_for

    data = cfg.model_dump(mode="json")
    outgoing, rates = {t.name for t in topics_for({"config": data})}, topic_rates(data)
    rows = []
    for t in TOPICS:
        msgtype = t.msgtype.replace("/msg/", "/")
        if t.name in outgoing:
            rate = rates[t.name]
            rate_text = "latched" if rate is None else f"{rate:g}"
            rows.append((t.name, msgtype, t.frame.split(",")[0], QOS_WORDS[t.qos], rate_text))
        elif t.direction == "in" and cfg.bridge.input in t.needs:
            rows.append((t.name, msgtype, t.frame or "-", QOS_WORDS[t.qos], "in"))
    return rows


TOPIC_COLUMNS = ("topic", "type", "frame", "QoS", "rate [Hz]")


def _print_topics(cfg: EpisodeConfig) -> None:
    """The topic table where the console is wide enough for it, else two lines a topic
    (80 columns, and piped output, which rich takes as 80 wide)."""
    rows = _topic_rows(cfg)
    title = f"fwavsim bridge: {cfg.name} (docs/ros2.md)"
    widths = [max(len(r[k]) for r in [TOPIC_COLUMNS, *rows]) for k in range(5)]
    if sum(widths) + 3 * len(widths) + 1 <= console.width:
        table = Table(title=escape(title))
        for col in TOPIC_COLUMNS:
            table.add_column(escape(col), no_wrap=True)
        for row in rows:
            table.add_row(*row)
        console.print(table)
        return
    console.print(title, highlight=False)
    for topic, msgtype, frame, qos, rate in rows:
        parts = [
            {"latched": "", "in": "in"}.get(rate, f"{rate} Hz"),  # latched: its QoS says so
            f"frame {frame}" if frame not in ("", "-") else "",
            qos,
        ]
        console.print(f"{topic}  {msgtype}", highlight=False, soft_wrap=True)
        console.print("    " + ", ".join(p for p in parts if p), highlight=False, soft_wrap=True)


def _bridge_line(index: int, stats: dict) -> str:
    """One episode's bridge figures, in words."""

    def ms(d: dict) -> str:
        return f"p50 {d['p50'] * 1e3:.2f} ms, p99 {d['p99'] * 1e3:.2f} ms" if d["n"] else "none"

    rtf = stats["real_time_factor"]
    text = f"episode {index:04d}: real-time factor {rtf:.2f}" if rtf else f"episode {index:04d}:"
    if stats["mode"] == "paced":
        late = stats["lateness_s"]
        text += f"; lateness {ms(late)} ({late['late_over_1ms']} updates over 1 ms)"
    if stats["input"] != "none":
        ticks = ", ".join(f"{k} {v}" for k, v in stats["input_ticks"].items())
        text += (
            f"; input ticks: {ticks}; command latency {ms(stats['command_latency_s'])}; "
            f"{stats['timeouts']} timeouts, failsafe engaged {stats['failsafe_engaged']}x"
        )
    return escape(text)
