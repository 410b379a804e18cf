"""``python -m sb3_es.enjoy``: rl-zoo3's enjoy CLI with sb3-es registered explicitly (same flags)."""

from sb3_es.zoo import register


def main() -> None:
    """Register sb3-es with rl-zoo3, then run rl-zoo3's enjoy CLI on ``sys.argv``."""
    register()
    from rl_zoo3.enjoy import enjoy

    enjoy()


if __name__ == "__main__":
    main()
