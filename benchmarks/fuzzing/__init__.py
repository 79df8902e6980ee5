"""The MAVLink fuzzer's parts (``benchmarks/fuzz.py`` is its command): inputs, coverage
feedback and the target vehicle."""
