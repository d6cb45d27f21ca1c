"""Speed benchmarks (``python -m bench``, ``make bench``): ratios against peers measured in the same run."""
