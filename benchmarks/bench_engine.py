"""Engine speed benchmark: ``python benchmarks/bench_engine.py [--quick]`` prints the JSON report."""
import json
import sys

from piezohybrid.bench import run_bench

if __name__ == "__main__":
    print(json.dumps(run_bench(quick="--quick" in sys.argv), indent=2))
