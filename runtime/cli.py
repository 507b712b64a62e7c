"""The ``qam`` command: a thin typer layer over the runtime (every command is a function call)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Optional

import typer

from runtime.console import Console
from runtime.errors import QamError

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="qam: robotic quality assessment runtime (zenoh bus, MCAP recording, deterministic replay).")
schema_app = typer.Typer(help="Print JSON Schemas.", no_args_is_help=True)
app.add_typer(schema_app, name="schema")
train_app = typer.Typer(help="Train the learned parts from the simulator's data.", no_args_is_help=True)
app.add_typer(train_app, name="train")
_state = {"quiet": False, "verbose": False}


@app.callback()
def _main(quiet: bool = typer.Option(False, "-q", "--quiet", help="no progress or info output"),
          verbose: bool = typer.Option(False, "-v", "--verbose", help="also show nodes' info/debug logs")) -> None:
    _state.update(quiet=quiet, verbose=verbose)


def _console() -> Console:
    return Console(quiet=_state["quiet"], verbose=_state["verbose"])


@app.command()
def run(mission: Optional[Path] = typer.Argument(None, help="mission file (default: missions/inspect.yaml, the whole inspection)"),
        out: Optional[Path] = typer.Option(None, "--out", help="run folder (default: recordings/<mission>-<UTC>)"),
        seed: Optional[int] = typer.Option(None, "--seed", help="override the mission seed"),
        duration: Optional[float] = typer.Option(None, "--duration", help="override duration_s (sim seconds)"),
        host: str = typer.Option("local", "--host", help="start only the nodes placed on this host"),
        join: list[str] = typer.Option([], "--join", help="join a run on another launcher (zenoh endpoint)"),
        namespace: Optional[str] = typer.Option(None, "--namespace", help="bus namespace (default: run folder name)"),
        only: Optional[str] = typer.Option(None, "--nodes", help="start only NODE[,NODE…]; the others' topics come from elsewhere (e.g. qam replay)"),
        rerun: Optional[str] = typer.Option(None, "--rerun", help="log live to Rerun: 'spawn' a viewer or 'save' an .rrd")) -> None:
    """Run a mission: start every node, supervise, record everything."""
    from runtime.mission import load_mission
    from runtime.rundir import namespace_for, new_run_dir, save_mission
    from runtime.supervisor import Supervisor

    m = load_mission(mission, seed)
    if duration is not None:
        from runtime.mission import with_builtin_clock
        nodes = [n for n in m.nodes if not (n.name == "clock" and m.clock.provider == "builtin")]
        m = with_builtin_clock(m.model_copy(update={"duration_s": duration, "nodes": nodes}))
    if rerun not in (None, "spawn", "save"):
        raise QamError(f"--rerun takes 'spawn' or 'save', not {rerun!r}")
    run_dir = new_run_dir(m, out)
    ns = namespace or namespace_for(run_dir)
    from runtime.mission import DEFAULT_MISSION
    source = (mission or DEFAULT_MISSION).read_text()
    names = [n for n in only.split(",") if n] if only else None
    unknown = [n for n in names or [] if n not in {x.name for x in m.nodes}]
    if unknown:
        raise QamError(f"--nodes: no node named {', '.join(unknown)} in {mission or DEFAULT_MISSION}")
    sup = Supervisor(m, run_dir, ns, host=host, join=join, console=_console(), rerun=rerun, only=names)
    m = m.model_copy(update={"bus": m.bus.model_copy(update={"listen": sup.listen or m.bus.listen})})
    sup.mission = m
    save_mission(run_dir, m, source)
    rc = sup.run()
    from runtime.reporting import report_if_inspected

    report_if_inspected(run_dir, _console())
    raise typer.Exit(rc)


@app.command()
def validate(missions: list[Path] = typer.Argument(..., help="mission file(s)")) -> None:
    """Check mission files (schema, components, wiring) without running them; every file is
    checked and reported, the exit code is non-zero when any is invalid."""
    from runtime.mission import load_mission

    failed: QamError | None = None
    for mission in missions:
        try:
            m = load_mission(mission)
        except QamError as err:
            if len(missions) == 1:
                raise
            _console().error(str(err))
            failed = err
            continue
        _console().info(f"{mission}: valid mission {m.name!r} with {len(m.nodes)} node(s)")
    if failed is not None:
        raise typer.Exit(failed.exit_code)


@schema_app.command("mission")
def schema_mission() -> None:
    """JSON Schema of the mission file."""
    from schemas.mission import Mission

    typer.echo(json.dumps(Mission.model_json_schema(), indent=2))


@schema_app.command("message")
def schema_message(name: str = typer.Argument(..., help="schema name, e.g. qam.Scalar")) -> None:
    """JSON Schema of a message type."""
    from schemas.message import message_type

    try:
        cls = message_type(name)
    except KeyError as exc:
        raise QamError(str(exc.args[0])) from None
    typer.echo(json.dumps(cls.model_json_schema(), indent=2))


@app.command()
def recover(recording: Path = typer.Argument(..., help="an .mcap whose writer was killed"),
            output: Optional[Path] = typer.Option(None, "-o", "--output", help="default: <name>.recovered.mcap")) -> None:
    """Rebuild a readable, indexed recording from a broken one (and its journal)."""
    from runtime.recording import recover as do_recover, resolve_recording

    rep = do_recover(resolve_recording(recording), output)
    _console().info(f"recovered {rep.from_file + rep.from_journal} messages on {rep.channels} topics "
                    f"({rep.from_file} from the file, {rep.from_journal} from its journal; file ended at {rep.stopped_at})"
                    f" -> {rep.output}")


@app.command()
def info(recording: Path = typer.Argument(..., help="recording (.mcap or run folder)")) -> None:
    """Topics, types, counts, rates, duration and size of a recording."""
    from runtime.inspect import print_info

    print_info(recording, _console())


@app.command()
def status(run_dir: Path = typer.Argument(..., help="the folder of a run that is going on"),
           connect: list[str] = typer.Option([], "--connect", help="zenoh endpoint(s) (default: where the run listens)"),
           namespace: Optional[str] = typer.Option(None, "--namespace", help="bus namespace (default: the run folder's name)"),
           timeout: float = typer.Option(3.0, "--timeout", help="seconds to wait for the runtime's answer")) -> None:
    """A live run's nodes and the state each is in (asked of its runtime); exit 2 when no run answers."""
    from rich.console import Console as RichConsole
    from rich.table import Table

    from runtime.rundir import namespace_for
    from runtime.status import live_states, run_endpoints

    endpoints = list(connect) or run_endpoints(run_dir)
    ns = namespace or namespace_for(run_dir)
    states = live_states(endpoints, ns, timeout)
    if not states:
        raise QamError(f"no run answers on {', '.join(endpoints)} in namespace {ns!r} (has it ended, or not started?)")
    table = Table(title=f"run {ns} on {endpoints[0]}")
    for col in ("node", "state", "incarnation", "exit", "detail"):
        table.add_column(col)
    for ev in states:
        table.add_row(ev.node, ev.state, str(ev.incarnation), "" if ev.exit_code is None else str(ev.exit_code), ev.detail)
    RichConsole(highlight=False).print(table)


@app.command()
def replay(recording: Path = typer.Argument(..., help="recording (.mcap or run folder)"),
           verify: bool = typer.Option(False, "--verify", help="re-run nodes on the recorded inputs and compare outputs"),
           nodes: Optional[str] = typer.Argument(None, help="with --verify: NODE[,NODE…] (default: every processing node)"),
           speed: float = typer.Option(1.0, "--speed", help="playback speed (sim time)"),
           max_speed: bool = typer.Option(False, "--max-speed", help="publish as fast as possible"),
           topics: list[str] = typer.Option([], "--topics", help="only these topics (repeatable)"),
           start: Optional[float] = typer.Option(None, "--start", help="start at this sim time (s)"),
           end: Optional[float] = typer.Option(None, "--end", help="stop at this sim time (s)"),
           listen: str = typer.Option("tcp/127.0.0.1:7447", "--listen", help="zenoh endpoint to listen on"),
           connect: list[str] = typer.Option([], "--connect", help="zenoh endpoint(s) to join instead"),
           namespace: Optional[str] = typer.Option(None, "--namespace", help="bus namespace (default: the recording's)"),
           jobs: int = typer.Option(2, "--jobs", help="with --verify: nodes re-run in parallel"),
           rerun: Optional[str] = typer.Option(None, "--rerun", help="NODE[,NODE…]: re-run these nodes (today's code) on "
                                               "the recorded inputs and write a new run folder (--out) with their outputs"),
           out: Optional[Path] = typer.Option(None, "--out", help="with --rerun: the new run folder")) -> None:
    """Publish a recording back onto the bus, prove the run is reproducible (--verify), or re-run
    nodes on its inputs into a new run folder (--rerun NODE --out DIR)."""
    if rerun is not None:
        if verify or nodes:
            raise QamError("--rerun takes its nodes itself; not with --verify")
        if out is None:
            raise QamError("--rerun needs --out DIR (a new run folder)")
        from runtime.processes import child_env

        names = [n for n in rerun.split(",") if n]
        if not names:
            raise QamError("--rerun needs at least one node name")
        proc = subprocess.run([sys.executable, "-m", "runtime.rerun", str(recording), ",".join(names), str(out)],
                              env=child_env())
        raise typer.Exit(proc.returncode)
    if out is not None:
        raise QamError("--out is only taken with --rerun")
    if verify:
        from runtime.verify import verify_recording

        names = [n for n in nodes.split(",") if n] if nodes else None
        raise typer.Exit(verify_recording(recording, names, _console(), jobs=jobs))
    if nodes:
        raise QamError("node names are only taken with --verify")
    from runtime.replay import replay_recording

    replay_recording(recording, console=_console(), speed=None if max_speed else speed, topics=topics or None,
                     start_s=start, end_s=end, listen=[] if connect else [listen], connect=connect,
                     namespace=namespace)


@app.command()
def view(recording: Path = typer.Argument(..., help="recording (.mcap or run folder)"),
         save: Optional[Path] = typer.Option(None, "--save", help="write an .rrd instead of spawning the viewer")) -> None:
    """Show a recording in Rerun (3D scene, camera images, plots, logs)."""
    from runtime.viewer import view_recording

    view_recording(recording, save, _console())


@app.command()
def report(run_dir: Path = typer.Argument(..., help="run folder")) -> None:
    """Write report.json (the schema of ground_truth.json, masks beside it) and report.html."""
    from runtime.reporting import write_report

    json_path, html_path = write_report(run_dir)
    _console().info(f"wrote {json_path} and {html_path}")


@app.command()
def evaluate(run_dir: Path = typer.Argument(..., help="run folder (with scene/ground_truth.json)"),
             ground_truth: Optional[Path] = typer.Argument(None, help="or: REPORT.json GROUND_TRUTH.json")) -> None:
    """The accuracy table against the truth (per quantity: truth, measured, error, target, pass);
    writes evaluation.json; exits 1 when a target is missed."""
    from runtime.reporting import evaluate_run

    raise typer.Exit(evaluate_run(run_dir, ground_truth, _console()))


@train_app.command("screws")
def train_screws(out: Optional[Path] = typer.Option(None, "--out", help="weights folder (default: the shipped one)"),
                 seed: int = typer.Option(0, "--seed", help="model init, batch order, augmentation"),
                 data_seed: int = typer.Option(1, "--data-seed", help="poses, lights and lens draws of the dataset"),
                 views: int = typer.Option(100, "--views", help="camera views per training scene"),
                 scenes: Optional[int] = typer.Option(None, "--scenes", help="only the first N training scenes"),
                 hard_negatives: float = typer.Option(4.0, "--hard-negatives", min=0, max=10,
                                                      help="the training scenes' nail heads, specks and holes, "
                                                           "times the default scene's"),
                 epochs: int = typer.Option(14, "--epochs"),
                 steps: Optional[int] = typer.Option(None, "--steps", help="stop after this many steps (a smoke run)"),
                 threads: int = typer.Option(2, "--threads", min=1, help="torch threads (the result is reproducible "
                                             "for a given count; the card records it)"),
                 cache: Optional[Path] = typer.Option(Path("build/screw_dataset"), "--cache",
                                                      help="dataset cache folder ('' = regenerate)")) -> None:
    """The screw classifier (Xception-style CNN) on crops the simulator renders; writes weights and card.json."""
    from components.screws.model import WEIGHTS_DIR
    from components.screws.train import TrainConfig, train
    from components.sim.screw_dataset import TRAIN_SEEDS, VALIDATION_SEEDS, load_or_build

    config = TrainConfig(seed=seed, data_seed=data_seed, views_per_scene=views, hard_negatives=hard_negatives,
                         epochs=epochs, max_steps=steps,
                         threads=threads, out=out or WEIGHTS_DIR)
    console = _console()
    folder = cache if cache and str(cache) not in ("", ".") else None
    console.info(f"dataset: {scenes or len(TRAIN_SEEDS)} training scenes + {len(VALIDATION_SEEDS)} held out, {views} views each"
                 f"{'' if folder is None else f' (cached in {folder})'}")
    data = load_or_build(TRAIN_SEEDS[:scenes] if scenes else TRAIN_SEEDS, views, data_seed, folder,
                         hard_negatives=hard_negatives)
    held_out = load_or_build(VALIDATION_SEEDS, views, data_seed + 1, folder)
    result = train(config, data, held_out, log=console.info)
    h = result["card"]["held_out"]
    console.info(f"wrote {config.out / 'screw_cnn.pt'}; held-out accuracy {h['accuracy']:.4f}")


def main() -> None:
    # components are looked up from the working directory too (your own nodes, next to your missions)
    if os.getcwd() not in sys.path:
        sys.path.insert(0, os.getcwd())
    try:
        rc = app(standalone_mode=False)
        sys.exit(rc if isinstance(rc, int) else 0)
    except QamError as err:
        Console().error(str(err))
        sys.exit(err.exit_code)
    except typer.Exit as e:
        sys.exit(e.exit_code)
    except KeyboardInterrupt:
        sys.exit(130)
    except Exception as exc:  # usage errors from typer's (vendored) click
        kind = type(exc).__name__
        if hasattr(exc, "show") and hasattr(exc, "exit_code"):  # ClickException, UsageError, MissingParameter
            exc.show()
            sys.exit(exc.exit_code)
        if kind == "Abort":
            sys.exit(130)
        raise


if __name__ == "__main__":
    main()
