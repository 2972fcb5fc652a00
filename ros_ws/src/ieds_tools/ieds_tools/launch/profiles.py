"""Launch profiles (``config/profiles/<name>.yaml``): the nodes of a setup, validated, and where
their executables and parameter files are in the installed packages.

A *profile* lists the nodes of a setup: package, executable, parameter files
(``package:path``), an optional condition (``when: record``) and which node is *primary* (the
run ends when it exits). A node of ``kind: command`` is no ROS node but an ``ieds`` command
(``executable: bench-emulator``, ``args: [...]``). ``limits:`` are what a valid run keeps
(:mod:`ieds_tools.run_grade`).
"""
from __future__ import annotations

import importlib
import importlib.metadata
import importlib.util
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from ieds_common.paramfile import check_keys, packaged_names, packaged_or_path, read_yaml_mapping
from ieds_tools.errors import LaunchError
from ieds_tools.run_grade import RunLimits

PROFILE_DIR = Path(__file__).resolve().parents[1] / "config" / "profiles"
#: Executables that are lifecycle nodes: the launcher configures and activates them.
MANAGED_EXECUTABLES = ("plant_node", "bridge_node")
#: Node kinds of a profile: a ROS node (``--ros-args``), or an ``ieds`` command (no ROS).
NODE_KINDS = ("ros", "command")
#: The ``ieds`` command that runs the bench emulator as a process of its own.
EMULATOR_COMMAND = "bench-emulator"


# --- profiles -------------------------------------------------------------------------------

@dataclass(frozen=True)
class NodeSpec:
    """One node of a profile."""

    name: str
    package: str
    executable: str
    parameters: tuple[str, ...] = ()
    when: str | None = None
    kind: str = "ros"                  # NODE_KINDS
    args: tuple[str, ...] = ()         # kind command: the command's own arguments

    def enabled(self, conditions: Mapping[str, bool]) -> bool:
        return self.when is None or bool(conditions.get(self.when, False))


@dataclass(frozen=True)
class Profile:
    """A validated launch profile (``limits``: what a valid run keeps, see run_grade)."""

    name: str
    nodes: tuple[NodeSpec, ...]
    primary: str
    description: str = ""
    source: str = ""
    limits: RunLimits = field(default_factory=RunLimits)

    def node(self, name: str) -> NodeSpec:
        for n in self.nodes:
            if n.name == name:
                return n
        raise LaunchError(f"profile {self.name}: no node {name!r}")


def builtin_profiles() -> list[str]:
    return packaged_names(PROFILE_DIR)


def load_profile(spec: str | os.PathLike[str]) -> Profile:
    """Load a packaged profile by name (``sim``) or a YAML path."""
    path = packaged_or_path(spec, PROFILE_DIR)
    if path is None:
        raise LaunchError(f"unknown launch profile {str(spec)!r} (packaged: "
                          f"{', '.join(builtin_profiles()) or 'none'})")
    data = read_yaml_mapping(path, LaunchError, "launch profile")
    src = str(path)
    if not isinstance(data.get("nodes"), list):
        raise LaunchError(f"{src}: a profile needs 'profile' and a list 'nodes'")
    nodes = []
    for i, n in enumerate(data["nodes"]):
        if not isinstance(n, Mapping):
            raise LaunchError(f"{src}: nodes[{i}] must be a mapping")
        missing = [k for k in ("name", "package", "executable") if not n.get(k)]
        if missing:
            raise LaunchError(f"{src}: nodes[{i}] lacks {', '.join(missing)}")
        check_keys(n, ("name", "package", "executable", "parameters", "when", "kind", "args"),
                   LaunchError, f"{src}: nodes[{i}]")
        kind = str(n.get("kind") or "ros")
        if kind not in NODE_KINDS:
            raise LaunchError(f"{src}: node {n['name']}: kind {kind!r} must be one of "
                              f"{', '.join(NODE_KINDS)}")
        args = n.get("args") or []
        if not isinstance(args, list) or (args and kind != "command"):
            raise LaunchError(f"{src}: node {n['name']}: args {args!r} must be a list, and only "
                              f"a node of kind command takes them")
        if kind == "command" and n.get("parameters"):
            raise LaunchError(f"{src}: node {n['name']}: a node of kind command takes args, "
                              f"not ROS parameter files")
        params = n.get("parameters") or []
        for p in params:
            if not isinstance(p, str) or ":" not in p:
                raise LaunchError(f"{src}: node {n['name']}: parameter file {p!r} must be "
                                  f"'package:path'")
        nodes.append(NodeSpec(str(n["name"]), str(n["package"]), str(n["executable"]),
                              tuple(params), n.get("when"), kind, tuple(str(a) for a in args)))
    names = [n.name for n in nodes]
    if len(set(names)) != len(names):
        raise LaunchError(f"{src}: node names must be unique, got {names}")
    primary = data.get("primary") or names[0]
    if primary not in names:
        raise LaunchError(f"{src}: primary {primary!r} is not a node ({', '.join(names)})")
    try:
        limits = RunLimits.from_mapping(data.get("limits"), src)
    except ValueError as exc:
        raise LaunchError(str(exc)) from None
    return Profile(str(data.get("profile") or path.stem), tuple(nodes), primary,
                   str(data.get("description") or ""), src, limits)


def package_dirs(package: str) -> list[Path]:
    """Candidate directories of an importable Python package.

    A regular package's own directory; with an editable install seen from a checkout (the
    project directory ``ieds_plant/`` then shadows the package as a namespace) also the
    directory of the package's console-script modules and the namespace portions.
    """
    out: list[Path] = []
    try:
        mod = importlib.import_module(package)
    except ImportError:
        mod = None
    origin = getattr(mod, "__file__", None) if mod is not None else None
    if origin:
        out.append(Path(origin).resolve().parent)
    for ep in importlib.metadata.entry_points(group="console_scripts"):
        name = ep.value.split(":")[0]
        if name.split(".")[0] == package and "." in name:
            try:
                spec = importlib.util.find_spec(name)
            except (ImportError, ValueError):
                spec = None
            if spec is not None and spec.origin:
                out.append(Path(spec.origin).resolve().parent)
    for loc in getattr(mod, "__path__", []) if mod is not None else []:
        out += [Path(loc) / package, Path(loc)]
    if not out:
        raise LaunchError(f"package {package} is not installed (pip install -e {package})")
    return list(dict.fromkeys(out))


def resolve_param_file(ref: str) -> Path:
    """``package:relative/path`` -> the file inside the installed package."""
    pkg, _, rel = ref.partition(":")
    tried = []
    for d in package_dirs(pkg):
        path = d / rel
        if path.is_file():
            return path
        tried.append(str(path))
    raise LaunchError(f"parameter file {ref} not found (looked for {', '.join(tried)})")


def node_module(package: str, executable: str) -> str:
    """The module of a console script (``plant_node`` -> ``ieds_plant.plant_node``)."""
    for ep in importlib.metadata.entry_points(group="console_scripts"):
        if ep.name == executable and ep.value.split(":")[0].split(".")[0] == package:
            return ep.value.split(":")[0]
    guess = f"{package}.{executable}"
    if importlib.util.find_spec(guess) is None:
        raise LaunchError(f"executable {executable} of package {package} not found")
    return guess


