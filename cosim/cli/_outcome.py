"""What an interrupt leaves behind, told truthfully: the message of a Ctrl-C."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # for the annotations only: the command line imports these when a command writes files
    from ..fileio import OutputStage
    from ..sweep import SweepProgress

__all__ = ["Outcome"]


class Outcome:
    """What the command has written so far, for the message of a Ctrl-C.

    A command sets :attr:`out` once its output folder is checked, :attr:`stage` when it starts writing its
    files into a :class:`cosim.fileio.OutputStage`, and a sweep :attr:`sweep`.
    """

    def __init__(self) -> None:
        self.out: Path | None = None
        self.stage: OutputStage | None = None
        self.sweep: SweepProgress | None = None

    def interrupted(self) -> str:
        """The one line that says what an interrupt left behind."""
        if self.sweep is not None:
            s = self.sweep
            if s.finished:
                return f"interrupted after the sweep was complete in {s.out} (summary written)"
            return (
                f"interrupted: {s.done} of {s.total} runs done ({s.new} in this call), their files are complete in "
                f"{s.out / 'runs'}; no summary was written; run the same command again to continue"
            )
        if self.stage is not None and self.stage.committed:
            return f"interrupted after this run's files were complete in {self.out} (all of them replaced)"
        if self.out is not None and self.out.is_dir() and any(p.name[:1] != "." for p in self.out.iterdir()):
            return f"interrupted; no result file was written (the files in {self.out} are as they were)"
        return "interrupted; no result file was written"
