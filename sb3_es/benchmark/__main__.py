import sys

from sb3_es.benchmark.cli import main

sys.exit(main())
