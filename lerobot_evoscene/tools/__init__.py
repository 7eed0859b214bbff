"""Command-line tools: deployment export, diagnostics, benchmarks."""
