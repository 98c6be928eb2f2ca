"""``python -m mrb_gym.identify``."""
import sys

from .cli import main

sys.exit(main())
