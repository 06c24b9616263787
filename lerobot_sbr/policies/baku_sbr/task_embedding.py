"""Sentence embeddings of the ``task`` string for the optional language conditioning of ``baku_sbr``.

Two embedders, both frozen and kept out of the policy's state dict:

* ``hash``: a hashed bag of words and character trigrams, L2-normalised. It needs no download and gives
  different tasks different, stable embeddings (its similarity is lexical, not semantic); it suits datasets
  with a fixed set of task strings.
* any other name: a `sentence-transformers <https://www.sbert.net>`_ model (BAKU uses
  ``sentence-transformers/all-MiniLM-L6-v2``), which needs ``pip install sentence-transformers``.
"""

from __future__ import annotations

import hashlib
import re

import torch


class TaskEmbedder:
    """Embeds task strings, caching one embedding per distinct string.

    Args:
        name: ``hash`` or a sentence-transformers model name.
        dim: Embedding width of ``hash`` (ignored for sentence-transformers models).
    """

    def __init__(self, name: str, dim: int = 384):
        self.name = name
        self._cache: dict[str, torch.Tensor] = {}
        if name == "hash":
            if dim < 8:
                raise ValueError(f"`task_embedding_dim` must be at least 8, got {dim}.")
            self.dim = dim
            self._model = None
        else:
            try:
                from sentence_transformers import SentenceTransformer
            except ImportError as e:
                raise ImportError(
                    f"The task embedder '{name}' needs the sentence-transformers package: "
                    "pip install sentence-transformers (or use --policy.task_embedder=hash)."
                ) from e
            self._model = SentenceTransformer(name, device="cpu")
            self.dim = int(self._model.get_sentence_embedding_dimension())

    def _hash_embed(self, text: str) -> torch.Tensor:
        vec = torch.zeros(self.dim)
        normalised = " ".join(re.findall(r"[a-z0-9]+", text.lower()))
        padded = f" {normalised} "
        grams = [f"w:{w}" for w in normalised.split()]
        grams += [f"c:{padded[i : i + 3]}" for i in range(max(len(padded) - 2, 0))]
        for gram in grams:
            digest = hashlib.blake2b(gram.encode(), digest_size=8).digest()
            value = int.from_bytes(digest, "little")
            vec[value % self.dim] += 1.0 if (value >> 63) & 1 else -1.0
        norm = vec.norm()
        return vec / norm if norm > 0 else vec

    def __call__(self, tasks: list[str], device: torch.device | str = "cpu") -> torch.Tensor:
        """Embeddings ``(len(tasks), dim)`` of ``tasks`` on ``device``."""
        missing = sorted({t for t in tasks if t not in self._cache})
        if missing:
            if self._model is None:
                for text in missing:
                    self._cache[text] = self._hash_embed(text)
            else:
                out = self._model.encode(missing, convert_to_tensor=True, normalize_embeddings=True)
                for text, emb in zip(missing, out, strict=True):
                    self._cache[text] = emb.detach().float().cpu()
        return torch.stack([self._cache[t] for t in tasks]).to(device)
