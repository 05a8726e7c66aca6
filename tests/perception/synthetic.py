"""The synthetic scenes moved to ``benchmarks/scenes.py`` (a benchmark must not import tests); re-exported here."""

import benchmarks.scenes as _scenes

globals().update({k: v for k, v in vars(_scenes).items() if not k.startswith("__")})
