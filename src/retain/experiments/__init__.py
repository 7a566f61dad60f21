"""The paper's experiments: figure specs, sweeps that resume, statistics, plots, report."""
