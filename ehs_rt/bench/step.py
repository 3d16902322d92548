"""``ehs-rt bench step``: PLACEHOLDER until its issue lands (replace this whole module)."""

HELP = "(not yet built)"


def add_arguments(parser) -> None:
    pass


def run(args) -> int:
    print("ehs-rt bench step: not built yet")
    return 1
