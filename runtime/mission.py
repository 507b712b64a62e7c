"""Loading a mission file: YAML → :class:`schemas.mission.Mission`, then the graph checks.

Every problem is reported as ``file:line: key.path: what was expected``, all at once.
"""
from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from runtime.errors import MissionError
from schemas.mission import Mission, NodeSpec

BUILTIN_CLOCK = "components.clock.node:Clock"
DEFAULT_MISSION = Path(__file__).resolve().parent.parent / "missions" / "inspect.yaml"  # the whole inspection: `make run`, `qam run`


def load_component(path: str):
    """Import ``package.module:Class`` and check it is a Node."""
    from runtime.node import Node

    module_name, _, class_name = path.partition(":")
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:
        raise ImportError(f"cannot import module {module_name!r}: {type(exc).__name__}: {exc}") from None
    cls = getattr(module, class_name, None)
    if cls is None:
        raise ImportError(f"module {module_name!r} has no class {class_name!r}")
    if not (isinstance(cls, type) and issubclass(cls, Node)):
        raise ImportError(f"{path!r} is not a runtime.node.Node subclass")
    return cls


def _loc_text(loc: tuple) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "(top level)"


class _Lines:
    """Maps a key path to the line it came from, using PyYAML's node marks."""

    def __init__(self, text: str):
        try:
            self.root = yaml.compose(text)
        except yaml.YAMLError:
            self.root = None

    def line(self, loc: tuple) -> int | None:
        node, line = self.root, None
        for part in loc:
            if node is None:
                break
            line = node.start_mark.line + 1
            if isinstance(node, yaml.MappingNode):
                nxt = None
                for k, v in node.value:
                    if k.value == part:
                        nxt, line = v, k.start_mark.line + 1
                        break
                node = nxt
            elif isinstance(node, yaml.SequenceNode) and isinstance(part, int) and part < len(node.value):
                node = node.value[part]
            else:
                break
        if node is not None:
            line = node.start_mark.line + 1
        return line


def _shown(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _pydantic_problems(err: ValidationError, lines: _Lines, path: str, prefix: tuple = ()) -> list[str]:
    out = []
    for e in err.errors(include_url=False):
        loc = prefix + tuple(e["loc"])
        line = lines.line(loc)
        where = f"{path}:{line}" if line else path
        msg = e["msg"]
        if e["type"] == "extra_forbidden":
            msg = "unknown key (not part of the mission schema)"
        elif e["type"] == "missing":
            msg = "required key is missing"
        elif "input" in e and e["type"] not in ("model_type",):
            msg += f" (got {_shown(e['input'])})"
        out.append(f"{where}: {_loc_text(loc)}: {msg}")
    return out


def _raw_config_problems(data: dict, lines: _Lines, path: str) -> list[str]:
    """Component config errors, found even when the mission as a whole did not validate."""
    out: list[str] = []
    nodes = data.get("nodes")
    if not isinstance(nodes, list):
        return out
    for i, n in enumerate(nodes):
        if not (isinstance(n, dict) and isinstance(n.get("component"), str) and isinstance(n.get("config", {}), dict)):
            continue
        try:
            cls = load_component(n["component"])
            cls.Config.model_validate(n.get("config", {}))
        except ValidationError as err:
            out.extend(_pydantic_problems(err, lines, path, ("nodes", i, "config")))
        except ImportError:
            pass
    return out


def parse_mission(text: str, path: str = "<mission>") -> Mission:
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"{path}:{mark.line + 1}:{mark.column + 1}" if mark else path
        problem = getattr(exc, "problem", None) or str(exc)
        raise MissionError(path, [f"{where}: not valid YAML: {problem}"]) from None
    if not isinstance(data, dict):
        raise MissionError(path, [f"{path}: expected a mapping of mission keys, got {type(data).__name__}"])
    lines = _Lines(text)
    try:
        mission = Mission.model_validate(data)
    except ValidationError as err:
        raise MissionError(path, _pydantic_problems(err, lines, path) + _raw_config_problems(data, lines, path)) from None
    problems = check_graph(mission, lines, path)
    if problems:
        raise MissionError(path, problems)
    return with_builtin_clock(mission)


def load_mission(path: str | Path | None, seed: int | None = None) -> Mission:
    p = Path(path) if path else DEFAULT_MISSION
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise MissionError(str(p), [f"{p}: no such file"]) from None
    except IsADirectoryError:
        raise MissionError(str(p), [f"{p}: is a directory, not a mission file"]) from None
    except UnicodeDecodeError as exc:
        raise MissionError(str(p), [f"{p}: not a text file (byte {exc.start} is not UTF-8); a mission is YAML"]) from None
    except OSError as exc:
        raise MissionError(str(p), [f"{p}: cannot read: {exc.strerror}"]) from None
    mission = parse_mission(text, str(p))
    if seed is not None:
        mission = mission.model_copy(update={"seed": seed})
    return mission


def with_builtin_clock(mission: Mission) -> Mission:
    if mission.clock.provider != "builtin" or any(n.name == "clock" for n in mission.nodes):
        return mission
    clock = NodeSpec(name="clock", component=BUILTIN_CLOCK, config={
        "rate_hz": mission.clock.rate_hz, "real_time_factor": mission.clock.real_time_factor,
        "duration_s": mission.duration_s})
    return mission.model_copy(update={"nodes": [clock, *mission.nodes]})


def is_bundle(model) -> bool:
    """An input type the runtime assembles from several messages (``schemas.capture.Capture``)."""
    return hasattr(model, "manifest") and hasattr(model, "assemble")


def check_graph(mission: Mission, lines: _Lines, path: str) -> list[str]:
    """Components import, configs validate, every input is wired to an output of the same type,
    no truth topic feeds a node, and lockstep missions have no free-running sources."""
    from runtime.truth import is_truth_topic
    from schemas.std import Clock

    problems: list[str] = []

    def problem(loc: tuple, msg: str) -> None:
        line = lines.line(loc)
        problems.append(f"{path}:{line}: {_loc_text(loc)}: {msg}" if line else f"{path}: {_loc_text(loc)}: {msg}")

    if mission.clock.provider == "builtin":
        for i, n in enumerate(mission.nodes):
            if n.name == "clock" and n.component != BUILTIN_CLOCK:
                problem(("nodes", i, "name"), "'clock' is the builtin clock; rename the node or set clock.provider to it")
    classes = {}
    for i, n in enumerate(mission.nodes):
        try:
            classes[n.name] = load_component(n.component)
        except ImportError as exc:
            problem(("nodes", i, "component"), str(exc))
            continue
        try:
            classes[n.name].Config.model_validate(n.config)
        except ValidationError as err:
            problems.extend(_pydantic_problems(err, lines, path, ("nodes", i, "config")))
    outputs = {name: cls.port_types() for name, cls in classes.items()}
    services = {name: cls.services for name, cls in classes.items()}
    for i, n in enumerate(mission.nodes):
        cls = classes.get(n.name)
        if cls is None:
            continue
        for inp in n.inputs:
            if inp not in cls.inputs:
                problem(("nodes", i, "inputs", inp), f"{n.component} has no input {inp!r} (inputs: {sorted(cls.inputs) or 'none'})")
        for inp, model in cls.inputs.items():
            refs = n.sources(inp)
            if not refs and inp in cls.optional_inputs:
                continue
            if not refs:
                problem(("nodes", i, "inputs"), f"input {inp!r} ({getattr(model, 'schema_name', model.__name__)}) is not wired")
                continue
            for ref in refs:
                src, out = ref.split("/", 1)
                if is_truth_topic(ref):
                    problem(("nodes", i, "inputs", inp), f"{ref} is a truth topic (the simulator's exact answer, for "
                            f"evaluation and viewers only): no node may take it as an input")
                    continue
                wanted = model.manifest if is_bundle(model) else model
                if src not in outputs:
                    if src in classes or any(m.name == src for m in mission.nodes):
                        continue  # that node failed to load: already reported
                    problem(("nodes", i, "inputs", inp), f"no node named {src!r}")
                elif out not in outputs[src]:
                    problem(("nodes", i, "inputs", inp), f"node {src!r} has no output {out!r} (outputs: {sorted(outputs[src])})")
                elif outputs[src][out] is not wanted:
                    problem(("nodes", i, "inputs", inp),
                            f"type mismatch: {ref} is {outputs[src][out].schema_name}, input wants {wanted.schema_name}")
                elif is_bundle(model) and out not in classes[src].bundle_parts:
                    problem(("nodes", i, "inputs", inp), f"{ref} is not a bundle manifest of {mission.node(src).component}"
                            f" (its bundle_parts: {sorted(classes[src].bundle_parts) or 'none'})")
        for inp in n.queues:
            if inp not in cls.inputs:
                problem(("nodes", i, "queues", inp), f"{n.component} has no input {inp!r}")
        if mission.clock.lockstep and cls.step_hz and n.name != mission.clock_node:
            problem(("nodes", i, "component"), "a free-running source (step_hz) cannot run in lockstep: "
                    "use a timer on the sim clock")
        for client in n.calls:
            if client not in cls.clients:
                problem(("nodes", i, "calls", client), f"{n.component} has no client {client!r}")
        for client, (req, rep) in cls.clients.items():
            ref = n.calls.get(client)
            if ref is None:
                problem(("nodes", i, "calls"), f"client {client!r} is not wired")
                continue
            srv, svc = ref.split("/")
            if srv in services and svc not in services[srv]:
                problem(("nodes", i, "calls", client), f"node {srv!r} has no service {svc!r}")
            elif srv in services and services[srv][svc] != (req, rep):
                problem(("nodes", i, "calls", client), "request/reply types differ from the service's")
            elif srv not in services and not any(m.name == srv for m in mission.nodes):
                problem(("nodes", i, "calls", client), f"no node named {srv!r}")
    if mission.clock.provider != "builtin":
        prov = mission.clock.provider
        if prov in outputs and outputs[prov].get("clock") is not Clock:
            problem(("clock", "provider"), f"node {prov!r} has no output 'clock' of type qam.Clock")
    return problems


def topic_types(mission: Mission) -> dict[str, type]:
    """Every topic a mission can carry, with its message type (data and runtime topics)."""
    from schemas.std import Control, Heartbeat, Lifecycle, Log, StepAck, StepGrant, Trace

    types: dict[str, type] = {"_control": Control, "_lifecycle/runtime": Lifecycle, "_log/runtime": Log,
                              "_heartbeat/recorder": Heartbeat, "_lifecycle/recorder": Lifecycle,
                              "_log/recorder": Log}
    for n in mission.nodes:
        cls = load_component(n.component)
        for suffix, model in cls.port_types().items():
            types[f"{n.name}/{suffix}"] = model
        for svc, (req, _) in cls.services.items():
            types[f"{n.name}/{svc}/request"] = req
        for kind, model in (("_lifecycle", Lifecycle), ("_heartbeat", Heartbeat), ("_log", Log), ("_trace", Trace),
                            ("_lockstep/grant", StepGrant), ("_lockstep/ack", StepAck)):
            types[f"{kind}/{n.name}"] = model
    return types


def mission_yaml(mission: Mission) -> str:
    return yaml.safe_dump(mission.model_dump(mode="json"), sort_keys=False)
