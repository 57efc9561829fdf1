"""workers: the stages photo -> result, the worker process, the benchmark."""
