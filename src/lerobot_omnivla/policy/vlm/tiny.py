"""A tiny random SmolVLM (the Idefics3 family of SmolVLM2 and SmolVLA) written to a folder, for offline tests.

`write_tiny_smolvlm(folder)` saves what `from_pretrained` reads from a Hub repo of that family: the model
config (`SmolVLMConfig` with a SigLIP-style vision tower, pixel-shuffle connector and a Llama text model),
random weights (`model.safetensors`), a locally made tokenizer and the `SmolVLMProcessor` (image and
video processors). Both our `--policy.backbone=vlm --policy.vlm.model_name=<folder>` and LeRobot's own
`--policy.type=smolvla --policy.vlm_model_name=<folder>` load it like the real SmolVLM2.
"""

from __future__ import annotations

from pathlib import Path

# Special tokens of the SmolVLM tokenizers; SmolVLA reads `fake_image_token_id` and
# `global_image_token_id` from the tokenizer, the processor reads the rest.
_NAMED_TOKENS = {
    "fake_image_token": "<fake_token_around_image>",
    "image_token": "<image>",
    "global_image_token": "<global-img>",
    "end_of_utterance_token": "<end_of_utterance>",
    "video_token": "<video>",
}
_BOS, _EOS = "<|im_start|>", "<|im_end|>"


def _write_tokenizer(folder: Path):
    """A byte-level tokenizer with no merges (every string tokenizes, one token per byte) and the
    SmolVLM special tokens."""
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers
    from transformers import PreTrainedTokenizerFast

    chars = sorted(pre_tokenizers.ByteLevel.alphabet())
    vocab = {c: i for i, c in enumerate(chars)}
    for token in (_BOS, _EOS, *_NAMED_TOKENS.values()):
        vocab[token] = len(vocab)
    backend = Tokenizer(models.BPE(vocab=vocab, merges=[], unk_token=_EOS))
    backend.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    backend.decoder = decoders.ByteLevel()
    tokenizer = PreTrainedTokenizerFast(
        tokenizer_object=backend, bos_token=_BOS, eos_token=_EOS, pad_token=_EOS, unk_token=_EOS,
        extra_special_tokens=dict(_NAMED_TOKENS),
    )
    tokenizer.model_max_length = 512
    return tokenizer


def write_tiny_smolvlm(
    folder: str | Path,
    text_hidden_size: int = 64,
    text_layers: int = 4,
    text_heads: int = 4,
    text_kv_heads: int = 2,
    vision_hidden_size: int = 32,
    vision_layers: int = 2,
    vision_heads: int = 2,
    image_size: int = 64,
    patch_size: int = 16,
    scale_factor: int = 2,
    seed: int = 0,
) -> Path:
    """Write a random SmolVLM of the given size (pixels for images, widths in channels) to `folder`.

    Each image gives ((image_size / patch_size) / scale_factor) ** 2 tokens (4 with the defaults).
    The defaults build a ~0.3 M parameter model in a fraction of a second.
    """
    import torch
    from transformers import SmolVLMConfig, SmolVLMForConditionalGeneration, SmolVLMProcessor
    from transformers.models.smolvlm.image_processing_smolvlm import SmolVLMImageProcessor
    from transformers.models.smolvlm.video_processing_smolvlm import SmolVLMVideoProcessor

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    tokenizer = _write_tokenizer(folder)
    tokens_per_image = ((image_size // patch_size) // scale_factor) ** 2
    config = SmolVLMConfig(
        vision_config=dict(
            hidden_size=vision_hidden_size, intermediate_size=vision_hidden_size * 4, num_hidden_layers=vision_layers,
            num_attention_heads=vision_heads, image_size=image_size, patch_size=patch_size,
        ),
        text_config=dict(
            model_type="llama", vocab_size=len(tokenizer), hidden_size=text_hidden_size,
            intermediate_size=text_hidden_size * 2, num_hidden_layers=text_layers, num_attention_heads=text_heads,
            num_key_value_heads=text_kv_heads, head_dim=text_hidden_size // text_heads, max_position_embeddings=1024,
            pad_token_id=tokenizer.pad_token_id, bos_token_id=tokenizer.bos_token_id,
            eos_token_id=tokenizer.eos_token_id,
        ),
        scale_factor=scale_factor,
        image_token_id=tokenizer.convert_tokens_to_ids(_NAMED_TOKENS["image_token"]),
        pad_token_id=tokenizer.pad_token_id,
    )
    torch.manual_seed(seed)
    SmolVLMForConditionalGeneration(config).save_pretrained(folder)
    size = {"longest_edge": image_size}
    processor = SmolVLMProcessor(
        image_processor=SmolVLMImageProcessor(size=size, max_image_size=size, do_image_splitting=False,
                                              image_mean=[0.5] * 3, image_std=[0.5] * 3),
        tokenizer=tokenizer,
        video_processor=SmolVLMVideoProcessor(size=size, max_image_size=size),
        image_seq_len=tokens_per_image,
    )
    processor.save_pretrained(folder)
    return folder
