"""Scene layer: TOML scenes turned into typed, validated configuration."""
