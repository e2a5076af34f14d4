"""YAML configs and presets; installed as ugt.configs so presets resolve in a checkout and in a wheel."""
