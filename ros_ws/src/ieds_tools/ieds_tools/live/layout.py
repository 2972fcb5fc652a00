"""The Foxglove layout shipped for the live view (``config/foxglove/ieds_live.json``), built
from the contract's names with the SDK's layout types (``foxglove.layouts``), so a renamed
topic or joint changes the layout with it.

Panels (contract v2: ``/ieds/state`` and ``/ieds/command``): half-shaft torque (the wheel's
effort: 2 Ta), motor and wheel speed, i_d / i_q, the 5th/7th harmonic-frame currents, T_ref with
T_target and the PD correction, the diagnostics summary and the raw state.
``python -m ieds_tools.live.layout`` writes the file again; a test checks that the shipped file
is what this module builds.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from ieds_common.contract import (
    COMMAND,
    COMMAND_INDEX,
    DIAGNOSTICS,
    HARMONIC_NAMES,
    JOINT_NAMES,
    STATE,
    STATE_INDEX,
)

LAYOUT_PATH = Path(__file__).resolve().parent.parent / "config" / "foxglove" / "ieds_live.json"


def _plot(title: str, series: list[tuple[str, str]]) -> Any:
    import foxglove.layouts as fl

    return fl.PlotPanel(title=title, config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=path, label=label, timestamp_method="receiveTime")
               for path, label in series], show_legend=True))


def build_layout() -> dict[str, Any]:
    """The live view's layout as Foxglove's layout JSON (a dict)."""
    import foxglove.layouts as fl

    motor, wheel = JOINT_NAMES.index("motor"), JOINT_NAMES.index("wheel")
    torque = _plot("half-shaft torque [N·m] (2 Ta)", [
        (f"{STATE}.effort[{wheel}]", "half-shaft torque")])
    speed = _plot("motor and wheel speed [rad/s]", [
        (f"{STATE}.velocity[{motor}]", "motor"),
        (f"{STATE}.velocity[{wheel}]", "wheel")])
    idq = _plot("i_d, i_q [A]", [(f"{STATE}.position[{STATE_INDEX['i_d']}]", "i_d"),
                                 (f"{STATE}.position[{STATE_INDEX['i_q']}]", "i_q")])
    harmonic = _plot("harmonic currents [A]", [
        (f"{STATE}.position[{STATE_INDEX['i_' + n]}]", f"i_{n}") for n in HARMONIC_NAMES])
    command = _plot("motor torque command [N·m]", [
        (f"{COMMAND}.position[{COMMAND_INDEX['t_ref']}]", "T_ref"),
        (f"{COMMAND}.position[{COMMAND_INDEX['t_target']}]", "T_target"),
        (f"{COMMAND}.position[{COMMAND_INDEX['pd_correction']}]", "PD correction")])
    diag = fl.DiagnosticsSummaryPanel(title="diagnostics", config=fl.DiagnosticsSummaryConfig(
        topic_to_render=DIAGNOSTICS))
    raw = fl.RawMessagesPanel(title="state", config=fl.RawMessagesConfig(topic_path=STATE))

    def column(*panels: Any) -> Any:
        return fl.SplitContainer(direction="column",
                                 items=[fl.SplitItem(content=p, proportion=1) for p in panels])

    layout = fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(content=column(torque, speed, command), proportion=2),
        fl.SplitItem(content=column(idq, harmonic), proportion=2),
        fl.SplitItem(content=column(diag, raw), proportion=1)]))
    return dict(json.loads(layout.to_json()))


def layout_text() -> str:
    return json.dumps(build_layout(), indent=2, ensure_ascii=False) + "\n"


def main() -> int:
    LAYOUT_PATH.parent.mkdir(parents=True, exist_ok=True)
    LAYOUT_PATH.write_text(layout_text())
    print(LAYOUT_PATH)
    return 0


if __name__ == "__main__":
    sys.exit(main())
