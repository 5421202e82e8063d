"""The machinery of long jobs, shared by dataset generation and the benchmark: atomic files,
output directories checked and locked before work, the chunk executor, the allocator settings."""
