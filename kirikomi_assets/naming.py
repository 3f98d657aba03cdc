"""Names: whole-word matching of mesh, material and joint names, and names made safe for USD and files.

A leaf module (no numpy, no pxr): the readers, detection, masks and writers all use it.
"""

from __future__ import annotations

import re

HAIR_WORDS = {"hair", "hairs", "hairstyle", "hairstyles", "haircut", "kami", "髪", "髮", "头发", "头髮", "bangs",
              "fringe", "ponytail", "twintail", "twintails", "ahoge", "maegami", "ushirogami", "yokogami", "sidehair",
              "backhair", "fronthair",
              # the word in the languages studios and marketplaces name meshes in (kana words are whole runs)
              "ヘア", "ヘアー", "かみ", "カミ", "かみのけ", "カミノケ",
              "헤어", "머리카락", "앞머리", "뒷머리", "옆머리", "머리털",  # Korean: hair; front, back, side hair
              "haar", "haare", "cheveux", "cabello", "pelo", "capelli", "cabelo", "volosy", "włosy", "wlosy", "saç"}
#: words that make a hair-looking name something else: facial hair, head coverings, what is worn in the hair
#: (a "HairBand", a "髪飾り" ornament, a "Hair_Flower") and clothes with fringes ("Skirt_Fringe")
NOT_HAIR_WORDS = {"brow", "brows", "eyebrow", "eyebrows", "mayu", "lash", "lashes", "eyelash", "eyelashes",
                  "beard", "mustache", "moustache", "hat", "cap", "helmet", "hood", "hoodie", "crown", "tiara",
                  "clip", "pin", "hairpin", "hairclip", "ribbon", "bow", "scarf", "veil",
                  "band", "hairband", "headband", "tie", "hairtie", "scrunchie", "comb", "kanzashi", "flower",
                  "flowers", "ornament", "ornaments", "accessory", "accessories", "acc", "jewel", "bead", "beads",
                  "beanie", "bonnet", "beret", "turban", "bandana", "circlet", "diadem", "halo", "earring", "earrings",
                  "headphone", "headphones", "headset", "earphone", "earphones", "earmuff", "earmuffs",
                  # the same in romaji and kana: hat, helmet, hairband, beard, headphones
                  "boushi", "kabuto", "kachusha", "katyusha", "hige", "髭", "ヒゲ", "ひげ",
                  "ヘッドホン", "ヘッドフォン",
                  "飾", "饰", "帽", "眉", "リボン", "ピン", "ゴム", "カチューシャ", "ヘアピン", "ヘアゴム",
                  "skirt", "dress", "shirt", "coat", "jacket", "sleeve", "sleeves", "cape", "cloak", "collar",
                  "shawl", "服", "スカート",
                  # horns and eyewear worn through or over the hair, often in the hair's material (a trial's horns)
                  "horn", "horns", "antler", "antlers", "tsuno", "角", "ツノ", "つの", "glasses", "goggles", "visor",
                  "megane", "眼鏡", "メガネ"}
#: head coverings that are also hair: a "Hair_Cap" or "HairCap" is the scalp shell of hair-card and marketplace
#: hair, a "Hair_Crown" the top of the head, a "hair helmet" game art's solid base under the cards. With a hair
#: word in one name they stay hair; a real cap or helmet in the hair's name rises off the skull, and the geometric
#: headwear test (``fit.headwear_pieces``) cuts it out
HAIR_SHELL_WORDS = {"cap", "crown", "helmet"}


def not_hair_words(*names: set[str]) -> set[str]:
    """The words that make a part something other than hair, from the words of each of its names (mesh, glTF
    mesh, material; see :func:`name_words`): :data:`NOT_HAIR_WORDS`, but for :data:`HAIR_SHELL_WORDS` in a name
    that also holds a hair word ("Hair_Cap" is hair; a mesh "Cap" in the material "Hair" is a cap)."""
    out: set[str] = set()
    for words in names:
        blocked = words & NOT_HAIR_WORDS
        out |= blocked - HAIR_SHELL_WORDS if words & HAIR_WORDS else blocked
    return out
#: words that make a head- or face-named part something worn on it, not the head (头饰, Head_Ornament, Face_Mask)
ORNAMENT_WORDS = {"饰", "飾", "ornament", "ornaments", "accessory", "accessories", "acc", "mask", "masks", "glasses",
                  "goggles", "megane", "visor", "マスク", "メガネ", "眼鏡", "面具", "口罩", "마스크", "안경"}
HEAD_WORDS = {"head", "atama", "頭", "头", "kopf", "tete", "tête", "cabeza", "testa", "cabeca", "cabeça"}
FACE_WORDS = {"face", "kao", "顔", "脸", "臉", "gesicht", "visage", "rosto", "얼굴"}
#: words meaning head and hair at once (Korean 머리): the hair where no other part is named hair and nothing
#: in its names says skin, else the head
HEAD_OR_HAIR_WORDS = {"머리"}
SKIN_WORDS = {"skin", "hada", "肌", "皮肤", "피부", "body", "身体", "体", "몸"}


#: CJK words matched whole before single ideographs
_CJK_COMPOUNDS = ("头发", "头髮")
_CJK_WORD = re.compile("|".join(_CJK_COMPOUNDS) + r"|[\u4e00-\u9fff]|[\u3040-\u309f]+|[\u30a0-\u30ff]+|"
                       r"[^\u3040-\u30ff\u4e00-\u9fff]+")


def name_words(name: str) -> list[str]:
    """Whole words of a name: splits camelCase, ``_``, ``-``, ``:``, ``.``, digits and spaces; lower-case."""
    text = re.sub(r"([a-z])([A-Z])", r"\1 \2", name)
    text = re.sub(r"([A-Z]+)([A-Z][a-z])", r"\1 \2", text)
    parts = re.split(r"[\s_\-:.|/0-9()\[\]]+", text)
    words = []
    for p in parts:
        if not p:
            continue
        # a CJK ideograph is a word of its own (前髪: 前, 髪) but for the compounds whose characters mean other
        # things alone (头发 'hair': 头 'head', 发 'send' / 发光 'glow'); a kana run is one word (ヘア, リボン)
        words.extend(_CJK_WORD.findall(p.lower()))
    return words


HEAD_JOINT_STOP_WORDS = {"top", "end", "tip", "nub", "null", "jaw", "headtop", "eye", "ear", "hair", "hat"}


def is_head_joint_name(name: str) -> bool:
    """Rig head joints by whole words: ``Head``, ``J_Bip_C_Head``, ``mixamorig:Head``, ``head_Armature``,
    ``Bip01 Head``; not ``HeadTop_End``, ``Head_end``, ``HeadHair``, ``forehead``."""
    words = name_words(name)
    return "head" in words and not (set(words) & HEAD_JOINT_STOP_WORDS)


_INVALID = re.compile(r"[^A-Za-z0-9_]")


def prim_name(name: str) -> str:
    """A valid USD prim name for ``name`` (identifier characters only, not starting with a digit)."""
    out = _INVALID.sub("_", name) or "mesh"
    return "_" + out if out[0].isdigit() else out




_UNSAFE_FILE = re.compile(r"[^A-Za-z0-9_.+\-]+")


def file_stem(name: str, fallback: str = "item") -> str:
    """A name that is safe as one file-name component: letters, digits, ``_``, ``-``, ``+`` and inner dots.

    Whatever a user or an asset names (a view, a hair mesh, a material) can become a file name in an
    output folder; this keeps it to one component (no ``/``, ``..`` or leading dot) of at most 100
    characters, so it can never point outside the folder.
    """
    out = _UNSAFE_FILE.sub("_", name).strip("._")[:100].strip("._")
    return out or fallback


def unique_file_stems(names: list[str], fallback: str = "item") -> list[str]:
    """:func:`file_stem` of each name, made distinct (``a/b`` and ``a_b`` both give ``a_b``: the second becomes
    ``a_b_2``), compared without case so that case-insensitive file systems keep them apart too."""
    out: list[str] = []
    used: set[str] = set()
    for name in names:
        stem = base = file_stem(name, fallback)
        k = 1
        while stem.lower() in used:
            k += 1
            stem = f"{base}_{k}"
        used.add(stem.lower())
        out.append(stem)
    return out
