"""``python -m perception.stereoho train-vqvae | train-encoder | eval`` (see ``perception.stereoho.cli``)."""

from perception.stereoho.cli import main

if __name__ == "__main__":  # guarded: the sim:cell cache's spawned workers import this module again
    raise SystemExit(main())
