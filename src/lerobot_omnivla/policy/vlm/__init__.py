"""`--policy.backbone=vlm`: OmniVLA on a Hugging Face vision-language model (reference section 2).

config.py (`VLMConfig`, `--policy.vlm.*`), loading.py (Hub id or folder, pretrained or random),
sequence.py (token layout, attention mask, positions, prompt), head.py (action and distance heads),
model.py (`OmniVLAVLM`), tiny.py (`write_tiny_smolvlm`, a tiny random SmolVLM for offline tests).
"""
