# Finetune: train on the current bucket only (the base behaviour); no extra settings.
{}
