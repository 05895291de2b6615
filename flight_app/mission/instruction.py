"""Which instruction authorizes a flight: the operator's own words, or a written instruction file
that is consumed by the flight it authorizes."""

from __future__ import annotations

from pathlib import Path


def take_instruction(instruction: str | None, instruction_file: str | Path | None) -> str | None:
    """``instruction`` as given, else the text of ``instruction_file``, which is consumed (renamed
    to ``*.taken``) so that each written instruction authorizes exactly one flight: a restart (a
    crash, the watchdog, a power blip) finds no file and only observes. None when there is none (a
    missing or empty file)."""
    if instruction:
        return str(instruction)
    if instruction_file is None:
        return None
    path = Path(instruction_file)
    try:
        text = " ".join(path.read_text().split())
        path.replace(path.with_name(path.name + ".taken"))
    except FileNotFoundError:
        return None
    return text or None
