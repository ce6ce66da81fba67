"""Loading the VLM (Hub id or local folder, pretrained or random) and saving its files with a policy.

A policy checkpoint keeps the VLM's config (already cut to the kept layers) and tokenizer in
`CHECKPOINT_SUBFOLDER`; its weights are in model.safetensors with the rest of the policy, so a checkpoint
folder rebuilds the policy without the Hub.
"""

from __future__ import annotations

from pathlib import Path

from torch import nn

CHECKPOINT_SUBFOLDER = "vlm"


def _check_family(model: nn.Module, source: str) -> None:
    missing = [name for name in ("vision_model", "connector", "text_model") if not hasattr(model, name)]
    if missing:
        raise ValueError(
            f"policy.vlm.model_name={source!r} is a {type(model).__name__}, which lacks {missing}: expected an "
            "image-text-to-text model of the SmolVLM / Idefics3 family (vision_model, connector, text_model)"
        )


def load_vlm(source: str, pretrained: bool, num_layers: int) -> tuple[nn.Module, object]:
    """(inner VLM model with vision_model/connector/text_model, tokenizer) from a Hub id or folder.

    The language-model head (vocabulary logits) is dropped: the policy reads hidden states only.
    """
    from transformers import AutoConfig, AutoModelForImageTextToText, AutoTokenizer

    try:
        tokenizer = AutoTokenizer.from_pretrained(source)
        if pretrained:
            full = AutoModelForImageTextToText.from_pretrained(source, attn_implementation="sdpa")
        else:
            full = AutoModelForImageTextToText.from_config(AutoConfig.from_pretrained(source),
                                                           attn_implementation="sdpa")
    except OSError as error:
        raise OSError(
            f"could not load the VLM from {source!r}: pass a Hub id that is reachable or cached, or a local folder "
            "with its config.json and tokenizer files (and model.safetensors unless "
            "--policy.vlm.load_vlm_weights=false): --policy.vlm.model_name=/path"
        ) from error
    model = full.model
    _check_family(model, source)
    text = model.text_model
    if 0 < num_layers < len(text.layers):
        # Keep the first layers only (SmolVLA does the same); the config follows so that the saved
        # config rebuilds exactly this depth.
        text.layers = text.layers[:num_layers]
        text.config.num_hidden_layers = num_layers
        if getattr(text.config, "layer_types", None):
            text.config.layer_types = text.config.layer_types[:num_layers]
        model.config.text_config.num_hidden_layers = num_layers
    if tokenizer.pad_token is None:
        tokenizer.pad_token = tokenizer.eos_token
    return model, tokenizer


def save_vlm_files(model: nn.Module, tokenizer, folder: Path) -> None:
    """Write the VLM's config and tokenizer (not its weights) so that `folder` rebuilds it."""
    folder.mkdir(parents=True, exist_ok=True)
    model.config.save_pretrained(folder)
    tokenizer.save_pretrained(folder)
    # Keep only JSON files: LeRobot's push_model_to_hub uploads *.json and *.safetensors, nothing else.
    for path in folder.iterdir():
        if path.suffix != ".json":
            path.unlink()
