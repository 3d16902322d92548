"""``ehs-rt bench loop``: PLACEHOLDER until its issue lands (replace this whole module)."""

HELP = "(not yet built)"


def add_arguments(parser) -> None:
    pass


def run(args) -> int:
    print("ehs-rt bench loop: not built yet")
    return 1
