"""A narrow passage, loaded from its scene file (examples/scenes/passage.toml).

python examples/passage.py [--quick] [--outdir results/passage]
"""

from pathlib import Path

import lyapunov_policy as lp
from pipeline import arguments, run

if __name__ == "__main__":
    args = arguments(__doc__)
    scene = lp.load_scene(Path(__file__).parent / "scenes" / "passage.toml")
    run(scene, args.outdir, args.quick, args.workers)
