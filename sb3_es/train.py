"""``python -m sb3_es.train``: rl-zoo3's train CLI with sb3-es registered explicitly (same flags)."""

from sb3_es.zoo import register


def main() -> None:
    register()
    from rl_zoo3.train import train

    train()


if __name__ == "__main__":
    main()
