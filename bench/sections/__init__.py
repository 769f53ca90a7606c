"""The suite's sections: each returns ``(results, markdown lines)`` for docs/benchmarks.json and .md."""
