"""GemNav model side: tokens, prompts, data loading, LoRA training, evaluation, policy."""
