"""A RepRapFirmware printer's tool offsets, for :class:`PtyPeer`: the :class:`Marlin` emulator's
framing and commands (RRF on USB answers in its Marlin compatibility mode, ``ok`` after each
line) with RRF's G10 in place of Marlin's.

``G10 P<t> X… Y… Z…`` sets tool ``t``'s offsets (mm); ``G10 P<t>`` with no axis, R or S word
reports them as ``GCodes::SetOrReportOffsets`` (``src/GCodes/GCodes.cpp``) does: ``Tool 0:
offsets X0.000 Y0.000 Z0.000, active/standby temperature(s) 0.0/0.0`` in 3.4 and later,
``Tool 0 offsets: X0.000 Y0.000 Z0.000, active/standby temperature(s): 0.0/0.0`` in 3.3. An
unknown tool gets ``Error: G10: Invalid tool number`` (``GetSpecifiedOrCurrentTool``'s
exception, which RRF prefixes with the command) and ok.
"""

from __future__ import annotations

from .marlin import WORD, Marlin


class RepRapFirmware(Marlin):
    def __init__(self, *, version: str = "3.5", tools: int = 1, **kwargs) -> None:
        super().__init__(**kwargs)
        self.version = version
        self.tool_offsets = {t: {"X": 0.0, "Y": 0.0, "Z": 0.0} for t in range(tools)}

    def _execute(self, text: str) -> list[str]:
        code, _, rest = text.partition(" ")
        if code.upper() != "G10":
            return super()._execute(text)
        self.executed.append(text)
        words = {k: float(v) for k, v in WORD.findall(rest.upper()) if v not in ("", "-", ".")}
        tool = int(words.get("P", 0))
        if tool not in self.tool_offsets:
            return ["Error: G10: Invalid tool number", "ok"]
        offsets = self.tool_offsets[tool]
        axes = {a: v for a, v in words.items() if a in offsets}
        if axes:
            offsets.update(axes)
            return ["ok"]
        values = " ".join(f"{a}{offsets[a] + 0.0:.3f}" for a in "XYZ")
        if self.version.startswith("3.3"):
            return [f"Tool {tool} offsets: {values}, active/standby temperature(s): 0.0/0.0",
                    "ok"]
        return [f"Tool {tool}: offsets {values}, active/standby temperature(s) 0.0/0.0", "ok"]
