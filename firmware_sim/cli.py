"""``ehs-plant``: PLACEHOLDER until the firmware_sim issue lands."""


def main() -> int:
    print("ehs-plant: not built yet")
    return 1
