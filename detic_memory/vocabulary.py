"""Run-time vocabulary: class names, their CLIP text embeddings, and the detector that classifies with them.

An open-vocabulary detector's classifier is a table of text embeddings (Eq. 2-3): CLIP's text encoder applied to
Detic's prompt ``"a " + name`` (underscores read as spaces), L2-normalised. Changing what the detector looks for is
swapping that table; nothing is retrained.

    vocabulary = encode_vocabulary(["mug", "laptop", "chair"], clip_weights="ViT-B-32.pt")
    set_model_vocabulary(model, vocabulary.embeddings)     # or predictor.set_vocabulary(names, clip_weights=...)

Where the embeddings come from:

- **CLIP's text encoder** (the PyPI package ``clip-anytorch``, the package Detic's own text encoder imports) with
  the weights file the user gives (``clip_weights=``, ``--clip-weights`` or the environment variable
  ``DETIC_MEMORY_CLIP_WEIGHTS``): OpenAI's ``ViT-B-32.pt``, the encoder of Detic's classifiers, or a state dict of
  the same architecture. Nothing is downloaded. Embeddings are cached on disk (``cache_dir=``, ``--embedding-cache``,
  ``DETIC_MEMORY_CACHE``, default ``~/.cache/detic_memory``) under a key of the weights file (path, size, modification
  time) and the texts: a second run with the same weights, prompt and names encodes nothing.
- **a precomputed** ``.npy`` (C x D, one row per name, e.g. from ``tools/dump_text_embeddings.py``);
- **a built-in vocabulary** (``coco``, ``lvis``, ``mp3d``): names with the CLIP embeddings shipped in
  ``datasets/metadata`` (as Detic's demo offers ``--vocabulary lvis``); no weights needed.

The memories are not rewritten by a new vocabulary: an implicit object memory stores object embeddings in CLIP's
text space, so a memory built under one vocabulary is read as a semantic map over another; the explicit object
memory's cell labels (Eq. 12) are recomputed over the new class embeddings.
"""
import hashlib
import json
import os
import warnings
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence

import numpy as np
import torch
import torch.nn.functional as F

from .io import atomic_write

__all__ = ["CLIP_WEIGHTS_ENV", "CACHE_ENV", "DETIC_PROMPT", "BUILTIN_VOCABULARIES", "Vocabulary", "parse_names",
           "read_names_file", "prompt_texts", "resolve_clip_weights", "clip_text_embeddings", "encode_vocabulary",
           "builtin_vocabulary", "vocabulary_from_file", "config_vocabulary", "dataset_class_names", "set_model_vocabulary",
           "add_vocabulary_arguments", "vocabulary_requested", "vocabulary_from_args"]

CLIP_WEIGHTS_ENV = "DETIC_MEMORY_CLIP_WEIGHTS"
CACHE_ENV = "DETIC_MEMORY_CACHE"
DETIC_PROMPT = "a {}"  # Detic's "a+cname" classifiers: "a " + the class name
BUILTIN_VOCABULARIES = ("coco", "lvis", "mp3d")


@dataclass
class Vocabulary:
    """Class names and their text embeddings (C x D, rows L2-normalised here), and where they came from."""

    names: List[str]
    embeddings: torch.Tensor
    source: str = ""
    extra: Dict[str, str] = field(default_factory=dict)

    def __post_init__(self):
        self.names = [str(n) for n in self.names]
        e = torch.as_tensor(self.embeddings).detach().to(torch.float32)
        if e.dim() != 2 or e.shape[0] != len(self.names):
            raise ValueError(f"vocabulary{f' from {self.source}' if self.source else ''}: {len(self.names)} names "
                             f"but embeddings of shape {tuple(e.shape)} (expected {len(self.names)} x D)")
        if not torch.isfinite(e).all() or (e.norm(dim=1) == 0).any():
            raise ValueError(f"vocabulary{f' from {self.source}' if self.source else ''}: an embedding is zero, "
                             "NaN or inf")
        self.embeddings = F.normalize(e, dim=1)

    def __len__(self) -> int:
        return len(self.names)

    def describe(self) -> dict:
        """For ``summary.json``: the names, the embedding size and the source."""
        return {"names": list(self.names), "dim": int(self.embeddings.shape[1]), "source": self.source, **self.extra}


# ---------------------------------------------------------------------------------------------------------- names
def _check_names(names: Sequence[str], source: str) -> List[str]:
    names = [str(n).strip() for n in names]
    names = [n for n in names if n]
    if not names:
        raise ValueError(f"{source}: no class names")
    seen, duplicates = set(), []
    for n in names:
        if n in seen and n not in duplicates:
            duplicates.append(n)
        seen.add(n)
    if duplicates:
        raise ValueError(f"{source}: duplicate class names {duplicates}")
    return names


def parse_names(text: str, source: str = "--vocabulary") -> List[str]:
    """``"chair, mug,laptop"`` -> ``["chair", "mug", "laptop"]`` (a ValueError for none or duplicates)."""
    return _check_names(str(text).split(","), f"{source} {text!r}")


def read_names_file(path: str) -> List[str]:
    """Class names from a ``.txt`` file (one a line; blank lines and lines starting with ``#`` skipped) or a
    ``.json`` list of strings."""
    if not os.path.isfile(path):
        raise FileNotFoundError(f"vocabulary file not found: {path}")
    with open(path, encoding="utf-8") as f:
        text = f.read()
    if path.endswith(".json"):
        try:
            names = json.loads(text)
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: not valid JSON ({e})") from e
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise ValueError(f"{path}: expected a JSON list of class names (strings)")
    else:
        names = [line for line in text.splitlines() if not line.strip().startswith("#")]
    return _check_names(names, path)


def prompt_texts(names: Sequence[str], prompt: str = DETIC_PROMPT) -> List[str]:
    """The texts encoded for ``names``: ``prompt`` with ``{}`` the name, underscores as spaces (Detic's)."""
    if "{}" not in prompt:
        raise ValueError(f"prompt {prompt!r} has no '{{}}' for the class name")
    return [prompt.format(str(n).replace("_", " ")) for n in names]


# ------------------------------------------------------------------------------------------------------ CLIP text
def resolve_clip_weights(clip_weights: Optional[str] = None, what: str = "the class names") -> str:
    """The CLIP weights file to use: ``clip_weights``, else ``$DETIC_MEMORY_CLIP_WEIGHTS``; a FileNotFoundError that
    says what to pass when there is none or it does not exist."""
    path = clip_weights or os.environ.get(CLIP_WEIGHTS_ENV, "")
    if not path:
        raise FileNotFoundError(
            f"encoding {what} needs CLIP's text encoder weights, and none were given: pass --clip-weights PATH "
            f"(Python: clip_weights=PATH) or set {CLIP_WEIGHTS_ENV}, e.g. OpenAI's ViT-B-32.pt (the encoder of Detic's "
            "classifiers; nothing is downloaded). Without weights, a precomputed .npy of text embeddings works too "
            "(--vocabulary-embeddings FILE with the names, or MODEL.ROI_BOX_HEAD.ZEROSHOT_WEIGHT_PATH), as does a "
            f"built-in vocabulary ({', '.join(BUILTIN_VOCABULARIES)})")
    if not os.path.isfile(path):
        source = "--clip-weights" if clip_weights else CLIP_WEIGHTS_ENV
        raise FileNotFoundError(f"{source} {path}: no such file (CLIP weights are never downloaded)")
    return path


_ENCODERS: Dict[tuple, object] = {}


def _clip_package():
    try:
        with warnings.catch_warnings():  # clip imports setuptools' deprecated pkg_resources
            warnings.simplefilter("ignore", UserWarning)
            import clip
    except ImportError as e:
        raise ImportError("CLIP's text encoder needs the package clip-anytorch (pip install clip-anytorch; it is in "
                          "requirements.txt)") from e
    return clip


def _clip_model(path: str, device):
    """CLIP loaded from ``path`` by the ``clip`` package's own loader (a JIT archive or a state dict), kept for the
    process. The loader builds the model before it copies the weights in, drawing its initial values: it draws from
    a fork of torch's random state, so that loading CLIP (or finding it loaded) leaves the caller's draws as they
    were: a run that encodes its vocabulary draws its untrained detector as one that reads them from the cache."""
    stat = os.stat(path)
    key = (os.path.realpath(path), stat.st_size, stat.st_mtime_ns, str(device))
    if key not in _ENCODERS:
        clip = _clip_package()
        try:
            with warnings.catch_warnings(), torch.random.fork_rng(devices=[]):
                warnings.simplefilter("ignore", FutureWarning)  # torch.jit.load's deprecation, tried first on every file
                model, _ = clip.load(path, device=device, jit=False)
        except Exception as e:  # the loader raises many types for a file that is not CLIP
            raise ValueError(f"{path}: cannot be loaded as CLIP weights ({type(e).__name__}: {e})") from e
        _ENCODERS.clear()  # one model at a time: ViT-B/32 is 600 MB
        _ENCODERS[key] = model.eval()
    return _ENCODERS[key]


def _cache_path(cache_dir: Optional[str], path: str, texts: Sequence[str]) -> str:
    stat = os.stat(path)
    ident = json.dumps({"weights": os.path.realpath(path), "size": stat.st_size, "mtime_ns": stat.st_mtime_ns,
                        "texts": list(texts)}, sort_keys=True)
    root = cache_dir or os.environ.get(CACHE_ENV) or os.path.join(os.path.expanduser("~"), ".cache", "detic_memory")
    return os.path.join(root, "text_embeddings", hashlib.sha256(ident.encode()).hexdigest()[:32] + ".npz")


def _read_cache(cache: str, texts: Sequence[str]) -> Optional[torch.Tensor]:
    if not os.path.isfile(cache):
        return None
    try:
        with np.load(cache, allow_pickle=False) as data:
            if list(data["texts"]) != list(texts):
                return None
            return torch.from_numpy(np.array(data["embeddings"], dtype=np.float32))
    except (OSError, ValueError, KeyError):
        return None  # an unreadable cache entry is encoded again and replaced


def clip_text_embeddings(texts: Sequence[str], clip_weights: Optional[str] = None, cache_dir: Optional[str] = None,
                         device=None) -> torch.Tensor:
    """CLIP text embeddings of ``texts`` (encoded as given, no prompt added): (N, D) float32 on the CPU, rows
    L2-normalised. ``clip_weights``: the weights file (default ``$DETIC_MEMORY_CLIP_WEIGHTS``); ``cache_dir``: the
    embedding cache (default ``$DETIC_MEMORY_CACHE`` or ``~/.cache/detic_memory``); ``device``: where CLIP runs
    (default: CUDA when available)."""
    texts = [str(t) for t in texts]
    if not texts:
        raise ValueError("no texts to encode")
    path = resolve_clip_weights(clip_weights, what=f"{texts[:3]}{'...' if len(texts) > 3 else ''}")
    cache = _cache_path(cache_dir, path, texts)
    cached = _read_cache(cache, texts)
    if cached is not None:
        return cached
    clip = _clip_package()
    if device is None:
        device = "cuda" if torch.cuda.is_available() else "cpu"
    model = _clip_model(path, device)
    rows = []
    with torch.no_grad():
        for start in range(0, len(texts), 256):  # batches of texts, not a loop over pixels
            tokens = clip.tokenize(texts[start:start + 256], truncate=True).to(device)
            rows.append(model.encode_text(tokens).float().cpu())
    embeddings = F.normalize(torch.cat(rows), dim=1)
    if not torch.isfinite(embeddings).all():
        raise ValueError(f"{path}: CLIP gave non-finite text embeddings")
    os.makedirs(os.path.dirname(cache), exist_ok=True)
    atomic_write(cache, lambda f: np.savez(f, embeddings=embeddings.numpy(), texts=np.array(texts),
                                           weights=np.array(os.path.realpath(path))))
    return embeddings


def encode_vocabulary(names: Sequence[str], clip_weights: Optional[str] = None, prompt: str = DETIC_PROMPT,
                      cache_dir: Optional[str] = None, device=None) -> Vocabulary:
    """The vocabulary of ``names``, each encoded by CLIP as ``prompt`` with the name (underscores as spaces)."""
    names = _check_names(names, "vocabulary")
    path = resolve_clip_weights(clip_weights, what=f"the vocabulary {names[:3]}{'...' if len(names) > 3 else ''}")
    embeddings = clip_text_embeddings(prompt_texts(names, prompt), path, cache_dir, device)
    return Vocabulary(names, embeddings, source=f"clip:{path}", extra={"prompt": prompt})


# ----------------------------------------------------------------------------------------- files and built-ins
def vocabulary_from_file(names: Sequence[str], path: str) -> Vocabulary:
    """``names`` with the rows of a precomputed ``.npy`` of text embeddings (one row per name, in order)."""
    from .modeling.zero_shot import load_text_embeddings

    names = _check_names(names, "vocabulary")
    embeddings = load_text_embeddings(path)
    if embeddings.shape[0] != len(names):
        raise ValueError(f"{path}: {embeddings.shape[0]} rows of text embeddings for {len(names)} names; give one "
                         "row per name, in the names' order")
    return Vocabulary(names, embeddings, source=f"file:{path}")


def builtin_vocabulary(name: str) -> Vocabulary:
    """A vocabulary shipped with its CLIP embeddings (Detic's ``a+cname`` files in ``datasets/metadata``): ``coco``
    (the 80 COCO classes, Detectron2's names), ``lvis`` (the 1203 LVIS v1 classes), ``mp3d`` (the 20 Matterport3D
    rows of ``classes.json``)."""
    from .paths import resolve_project_path

    if name == "coco":
        from detectron2.data.datasets.builtin_meta import COCO_CATEGORIES

        names, file = [c["name"] for c in COCO_CATEGORIES if c["isthing"]], "coco_clip_a+cname.npy"
    elif name == "lvis":
        from detectron2.data.datasets.lvis_v1_categories import LVIS_CATEGORIES

        names, file = [c["name"] for c in sorted(LVIS_CATEGORIES, key=lambda c: c["id"])], "lvis_v1_clip_a+cname.npy"
    elif name == "mp3d":
        with open(resolve_project_path("datasets/metadata/classes.json")) as f:
            names, file = json.load(f)["rows_of_npy_files"], "mp3d_clip.npy"
    else:
        raise ValueError(f"no built-in vocabulary {name!r}; built-in: {', '.join(BUILTIN_VOCABULARIES)}")
    vocabulary = vocabulary_from_file(names, resolve_project_path(os.path.join("datasets/metadata", file)))
    vocabulary.source = f"builtin:{name}"
    return vocabulary


def config_vocabulary(cfg) -> Vocabulary:
    """The vocabulary a config's classifier is built with: the rows of ``MODEL.ROI_BOX_HEAD.ZEROSHOT_WEIGHT_PATH``
    (``ZEROSHOT_WEIGHT_ROWS``), named by the ``thing_classes`` of ``DATASETS.TEST[0]`` when that dataset is
    registered with as many classes (else ``class 0``, ``class 1``...)."""
    from .modeling.zero_shot import load_text_embeddings

    h = cfg.MODEL.ROI_BOX_HEAD
    path = getattr(h, "ZEROSHOT_WEIGHT_PATH", "")
    if not path or path == "rand":
        raise ValueError("the config's classifier has no text embeddings (MODEL.ROI_BOX_HEAD.ZEROSHOT_WEIGHT_PATH is "
                         f"{path!r}): name a vocabulary (--vocabulary, or set_vocabulary)")
    embeddings = load_text_embeddings(path, getattr(h, "ZEROSHOT_WEIGHT_ROWS", None))
    names = dataset_class_names(cfg, embeddings.shape[0])
    return Vocabulary(names, embeddings, source=f"config:{path}")


def dataset_class_names(cfg, count: int) -> List[str]:
    """The ``thing_classes`` of the config's first test (else train) dataset registered with ``count`` classes;
    ``class 0``, ``class 1``... when there is none."""
    from detectron2.data import MetadataCatalog

    for dataset in tuple(cfg.DATASETS.TEST) + tuple(cfg.DATASETS.TRAIN):
        if dataset in MetadataCatalog.list():
            names = MetadataCatalog.get(dataset).get("thing_classes")
            if names is not None and len(names) == count:
                return list(names)
    return [f"class {k}" for k in range(count)]


# ----------------------------------------------------------------------------------------------------- the model
def _box_predictors(model) -> list:
    from .modeling.object_embeddings import last_box_stage

    roi_heads = model.roi_heads
    last_box_stage(roi_heads)  # a TypeError for heads without a box predictor
    predictor = roi_heads.box_predictor
    return list(predictor) if isinstance(predictor, torch.nn.ModuleList) else [predictor]


def set_model_vocabulary(model, embeddings) -> None:
    """Classify with ``embeddings`` (C x D class text embeddings; a :class:`Vocabulary`'s) from now on: every box
    stage's classifier (this project's :class:`~detic_memory.modeling.zero_shot.ZeroShotClassifier` or Detic's
    ``ZeroShotClassifier``), the ROI heads' class count and an explicit object memory's class embeddings. Needs
    class-agnostic box regression (and masks), as Detic's models have; the memory itself is kept."""
    e = torch.as_tensor(embeddings.embeddings if isinstance(embeddings, Vocabulary) else embeddings)
    e = F.normalize(e.detach().to(torch.float32), dim=1)
    if e.dim() != 2 or e.shape[0] == 0:
        raise ValueError(f"class text embeddings must be C x D, got shape {tuple(e.shape)}")
    count, dim = e.shape
    predictors = _box_predictors(model)
    for k, predictor in enumerate(predictors):  # checks first: all or nothing
        classifier = getattr(predictor, "cls_score", None)
        if hasattr(classifier, "set_text_embeddings"):
            expected = classifier.embedding_dim
        elif torch.is_tensor(getattr(classifier, "zs_weight", None)):
            expected = classifier.zs_weight.shape[0]
        else:
            raise TypeError(f"box stage {k}'s classifier ({type(classifier).__name__}) does not classify with text "
                            "embeddings: a run-time vocabulary needs a zero-shot box predictor (Detic's heads with "
                            "USE_ZEROSHOT_CLS, or ZeroShotROIHeads / ZeroShotCascadeROIHeads)")
        if dim != expected:
            raise ValueError(f"the vocabulary's embeddings are {dim}-d but the classifier's are {expected}-d "
                             "(CLIP ViT-B/32's text space is 512-d): encode the names with the classifier's encoder")
        box_dim = len(predictor.box2box_transform.weights)
        outputs = [m.out_features for m in predictor.bbox_pred.modules() if isinstance(m, torch.nn.Linear)][-1:]
        if outputs != [box_dim]:  # Detic's bbox_pred is an MLP: its last layer's outputs
            raise ValueError(f"box stage {k} regresses boxes per class ({outputs[-1] // box_dim if outputs else '?'} "
                             "classes): a new vocabulary needs class-agnostic box regression "
                             "(MODEL.ROI_BOX_HEAD.CLS_AGNOSTIC_BBOX_REG True, as Detic's models)")
    roi_heads = model.roi_heads
    mask_predictor = getattr(getattr(roi_heads, "mask_head", None), "predictor", None) if getattr(
        roi_heads, "mask_on", False) else None
    if mask_predictor is not None and getattr(mask_predictor, "out_channels", 1) != 1:
        raise ValueError("the mask head predicts a mask per class: a new vocabulary needs class-agnostic masks "
                         "(MODEL.ROI_MASK_HEAD.CLS_AGNOSTIC_MASK True, as Detic's models)")
    for predictor in predictors:
        classifier = predictor.cls_score
        if hasattr(classifier, "set_text_embeddings"):
            classifier.set_text_embeddings(e)
        else:  # Detic's: zs_weight is D x (C + 1), a zero background column, normalised per column
            weight = torch.cat([e.t(), e.new_zeros(dim, 1)], dim=1)
            if getattr(classifier, "norm_weight", True):
                weight = F.normalize(weight, p=2, dim=0)
            classifier.zs_weight = weight.to(classifier.zs_weight)
        predictor.num_classes = count
    roi_heads.num_classes = count
    if getattr(roi_heads, "mask_head", None) is not None and hasattr(roi_heads.mask_head, "num_classes"):
        roi_heads.mask_head.num_classes = count
    memory = getattr(model, "memory", None) if getattr(model, "memory_store", None) is not None else None
    if memory is not None and hasattr(memory, "set_class_embeddings"):
        memory.set_class_embeddings(e)


# ------------------------------------------------------------------------------------------------- command lines
def add_vocabulary_arguments(parser) -> None:
    """The vocabulary flags of the tools (``run_stream``, ``export_map``, ``query_memory``)."""
    g = parser.add_argument_group("vocabulary (default: the config's classifier)")
    g.add_argument("--vocabulary", default=None,
                   help="what to detect: comma-separated class names (\"chair,mug,laptop\"; encoded by CLIP as "
                        f"'a <name>'), or a built-in vocabulary ({', '.join(BUILTIN_VOCABULARIES)})")
    g.add_argument("--vocabulary-file", default=None, help="class names, one a line (.txt) or a JSON list")
    g.add_argument("--vocabulary-embeddings", default=None,
                   help="a precomputed .npy of the names' text embeddings (one row per name) instead of CLIP")
    g.add_argument("--clip-weights", default=None,
                   help=f"CLIP weights file for the text encoder (default ${CLIP_WEIGHTS_ENV}; e.g. OpenAI's "
                        "ViT-B-32.pt; never downloaded)")
    g.add_argument("--prompt", default=DETIC_PROMPT, help="the prompt of each name (default Detic's 'a {}')")
    g.add_argument("--embedding-cache", default=None,
                   help=f"the text-embedding cache folder (default ${CACHE_ENV} or ~/.cache/detic_memory)")


def vocabulary_requested(args) -> bool:
    return bool(getattr(args, "vocabulary", None) or getattr(args, "vocabulary_file", None))


def vocabulary_from_args(cfg, args) -> Vocabulary:
    """The vocabulary the flags of :func:`add_vocabulary_arguments` name, else the config's."""
    if args.vocabulary and args.vocabulary_file:
        raise ValueError("give --vocabulary or --vocabulary-file, not both")
    if not vocabulary_requested(args):
        if args.vocabulary_embeddings:
            raise ValueError("--vocabulary-embeddings needs the names: --vocabulary or --vocabulary-file")
        return config_vocabulary(cfg)
    if args.vocabulary and args.vocabulary.strip() in BUILTIN_VOCABULARIES:
        return builtin_vocabulary(args.vocabulary.strip())
    names = parse_names(args.vocabulary) if args.vocabulary else read_names_file(args.vocabulary_file)
    if args.vocabulary_embeddings:
        return vocabulary_from_file(names, args.vocabulary_embeddings)
    return encode_vocabulary(names, args.clip_weights, args.prompt, args.embedding_cache)
