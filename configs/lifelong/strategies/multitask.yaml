# Multitask: every task's demonstrations at once, as a single-bucket stream. Its epoch count per size lives in the
# presets' strategy_overrides.multitask section (a size, not a method choice).
{}
