"""Errors the core raises for bad user input. Each carries one sentence meant for the user."""


class MannError(Exception):
    """Base class: the message is a complete sentence that can be shown as is."""


class PathError(MannError, ValueError):
    """The authored path (control points, path.json) is invalid."""


class BoneMapError(MannError, ValueError):
    """A bone map (a rig's mapping to the MANN joints, or its preset file) that cannot be used."""


class ModelError(MannError):
    """The model file is missing, unreadable or does not match this add-on's layout."""


def run_command(command, *args) -> int:
    """Run a CLI command: a MannError becomes its sentence on stderr and exit status 2."""
    import sys
    try:
        command(*args)
    except MannError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0
