"""The JAX-free foundation every layer imports: validation helpers, CLI argument helpers,
run-directory files and locks, the policy spec, version guards, the distributed runtime's launch
helpers and plain statistics."""
