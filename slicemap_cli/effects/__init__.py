"""Effects computed from slicemaps: one module per effect, arrays in and arrays out."""
