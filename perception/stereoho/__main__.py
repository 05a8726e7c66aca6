"""``python -m perception.stereoho train-vqvae | train-encoder | eval`` (see ``perception.stereoho.cli``)."""

from perception.stereoho.cli import main

raise SystemExit(main())
