"""What a corpus segment says: the fixed phrasings of the first demo model, or a generator drawn per segment.

"fixed" picks one of 5-7 phrasings per action (the bundled model's corpus; kept so its training stays
reproducible). "rich" builds a sentence per segment from parts: a subject ("a person", "someone", "the
man", ... or none: a bare imperative or an -ing fragment), a tense (-s, is -ing, past), one of several
verbs for the movement, one of several ways to say its direction or body part, an adverb of speed or
manner and filler words; a fifth of the time it uses a fixed phrasing or the action's name instead.
Everything is drawn from the corpus rng, so a corpus stays deterministic from its seed.

Torch-free (numpy only): the Blender side lists the words a demo model knows from here (vocabulary.py).
"""
from __future__ import annotations

import re

import numpy as np

PHRASINGS = ("fixed", "rich")

FIXED: dict[str, list[str]] = {
    "walk forward": ["walk forward", "a person walks forward", "walking ahead", "someone walks straight ahead",
                     "a man walks forward at a steady pace", "walk", "the person takes a few steps forward"],
    "walk backward": ["walk backward", "a person walks backwards", "walking backwards", "someone steps back",
                      "the person walks in reverse", "back up a few steps"],
    "turn left": ["turn left", "a person turns to the left", "turning left", "someone turns around to their left",
                  "rotate to the left", "the person turns left on the spot"],
    "turn right": ["turn right", "a person turns to the right", "turning right",
                   "someone turns around to their right", "rotate to the right", "the person turns right on the spot"],
    "side step left": ["side step left", "a person steps sideways to the left", "sidestepping to the left",
                       "shuffle to the left", "someone moves sideways to their left"],
    "side step right": ["side step right", "a person steps sideways to the right", "sidestepping to the right",
                        "shuffle to the right", "someone moves sideways to their right"],
    "run": ["run", "a person runs forward", "running", "jogging forward", "someone jogs ahead",
            "the person runs straight ahead"],
    "jump in place": ["jump in place", "a person jumps up and down", "jumping on the spot", "someone hops in place",
                      "jump", "the person jumps straight up"],
    "wave right hand": ["wave the right hand", "a person waves with their right hand", "waving the right arm",
                        "someone waves hello with the right hand", "wave with the right hand"],
    "wave left hand": ["wave the left hand", "a person waves with their left hand", "waving the left arm",
                       "someone waves hello with the left hand", "wave with the left hand"],
    "raise both arms": ["raise both arms", "a person raises both arms", "lifting both arms up",
                        "someone puts their arms up in the air", "raise the arms above the head", "hands up"],
    "squat": ["squat", "a person squats down", "squatting", "someone crouches down and stands back up",
              "do a squat", "bend the knees into a squat"],
    "kick": ["kick", "a person kicks", "kicking", "someone kicks forward with one leg", "a front kick",
             "the person kicks the air"],
    "jumping jacks": ["jumping jacks", "a person does jumping jacks", "doing jumping jacks",
                      "someone performs star jumps", "jumping jack exercise"],
    "stand still": ["stand still", "a person stands still", "standing", "someone stands in place", "idle", "stand"],
}

# Slots a complement may name: {fwd}, {back}, {side} / {bare} (the action's side, as a phrase / the bare word),
# {poss}, {place}.
_SLOTS = {
    "fwd": ["forward", "forwards", "ahead", "straight ahead", "straight", "in a straight line", "to the front"],
    "back": ["backward", "backwards", "back", "in reverse", "to the back", "rearward"],
    "poss": ["the", "their", "his", "her", "one's"],
    "place": ["in place", "on the spot", "where they are", "in one spot", "on the same spot"],
}
_SIDES = {"left": ["left", "to the left", "to their left", "to his left", "to her left", "leftward",
                   "towards the left", "to the left side"],
          "right": ["right", "to the right", "to their right", "to his right", "to her right", "rightward",
                    "towards the right", "to the right side"]}

# (verb, complements) per action: the verb is conjugated, the complements follow it.
_VERBS: dict[str, list[tuple[str, list[str]]]] = {
    "walk forward": [("walk", ["{fwd}", "", "{fwd} slowly", "a few steps {fwd}"]),
                     ("step", ["{fwd}"]), ("move", ["{fwd}", "{fwd} on foot"]), ("go", ["{fwd}"]),
                     ("stroll", ["{fwd}", ""]), ("march", ["{fwd}", ""]), ("take", ["a few steps {fwd}", "a walk"]),
                     ("pace", ["{fwd}"]), ("advance", ["", "on foot"])],
    "walk backward": [("walk", ["{back}"]), ("step", ["{back}"]), ("move", ["{back}"]), ("go", ["{back}"]),
                      ("back", ["up", "up a few steps", "off"]), ("take", ["a few steps {back}"]),
                      ("reverse", ["", "on foot"]), ("walk", ["{back} slowly"])],
    "turn left": [("turn", ["{side}", "around {side}", "{side} {place}", "{side} on the spot"]),
                  ("rotate", ["{side}"]), ("spin", ["{side}", "around {side}"]), ("pivot", ["{side}"]),
                  ("face", ["{side}"]), ("make", ["a {bare} turn", "a turn {side}"]),
                  ("swivel", ["{side}"])],
    "side step left": [("side step", ["{side}"]), ("sidestep", ["{side}"]), ("step", ["sideways {side}"]),
                       ("shuffle", ["{side}", "sideways {side}"]), ("move", ["sideways {side}"]),
                       ("slide", ["{side}", "sideways {side}"]), ("walk", ["sideways {side}"]),
                       ("shift", ["{side}"])],
    "run": [("run", ["", "{fwd}", "forward fast"]), ("jog", ["", "{fwd}"]), ("sprint", ["", "{fwd}"]),
            ("race", ["{fwd}"]), ("go", ["for a run", "for a jog"]), ("rush", ["{fwd}"])],
    "jump in place": [("jump", ["", "{place}", "up and down", "straight up", "up"]),
                      ("hop", ["", "{place}", "up and down"]), ("leap", ["up", "{place}"]),
                      ("bounce", ["{place}", "up and down"]), ("spring", ["up"]), ("do", ["a jump", "a hop"])],
    "wave right hand": [("wave", ["{poss} {side} hand", "with {poss} {side} hand", "{poss} {side} arm",
                                  "hello with {poss} {side} hand", "{side} hand", "using {poss} {side} hand"]),
                        ("raise", ["{poss} {side} hand and wave"]), ("greet", ["with {poss} {side} hand"])],
    "raise both arms": [("raise", ["both arms", "{poss} arms", "both hands", "both arms up", "the arms overhead"]),
                        ("lift", ["both arms", "{poss} arms up", "both hands up"]),
                        ("put", ["{poss} hands up", "both arms in the air", "{poss} arms above the head"]),
                        ("hold", ["both arms up", "{poss} hands up high"]), ("reach", ["up with both arms"]),
                        ("throw", ["{poss} arms up"])],
    "squat": [("squat", ["", "down", "down and up", "low"]), ("crouch", ["", "down", "down and stand up"]),
              ("bend", ["{poss} knees", "the knees and stand back up"]), ("do", ["a squat", "squats"]),
              ("drop", ["into a squat"]), ("sit", ["down into a squat"])],
    "kick": [("kick", ["", "forward", "with one leg", "the air", "with the foot", "out"]),
             ("do", ["a kick", "a front kick"]), ("swing", ["a leg forward", "one leg up"]),
             ("throw", ["a kick"])],
    "jumping jacks": [("do", ["jumping jacks", "some jumping jacks", "star jumps"]),
                      ("perform", ["jumping jacks", "star jumps"]), ("jump", ["jacks"]),
                      ("exercise", ["with jumping jacks"])],
    "stand still": [("stand", ["still", "", "{place}", "still and wait", "quietly"]), ("wait", ["", "{place}"]),
                    ("stay", ["still", "{place}", "put"]), ("remain", ["still", "standing"]),
                    ("rest", ["", "{place}"]), ("idle", [""]), ("do", ["nothing"])],
}
for _left, _right in (("turn left", "turn right"), ("side step left", "side step right"),
                      ("wave right hand", "wave left hand")):
    _VERBS[_right] = _VERBS[_left]  # the {side} / {bare} slots say which side
_SIDE_OF = {"turn left": "left", "turn right": "right", "side step left": "left", "side step right": "right",
            "wave right hand": "right", "wave left hand": "left"}

SUBJECTS = ["a person", "someone", "the man", "the woman", "a man", "a woman", "the person", "he", "she",
            "a figure", "the actor", "somebody"]
ADVERBS = ["slowly", "quickly", "fast", "briskly", "casually", "carefully", "calmly", "energetically",
           "steadily", "gently", "at a steady pace", "a few times", "for a while", "again", "happily",
           "with energy", "at a normal pace", "a little", "twice"]
FILLERS_BEFORE = ["then", "now", "just", "and", "next", "after that", "please", "okay", "so"]

_IRREGULAR_PAST = {"run": "ran", "do": "did", "stand": "stood", "put": "put", "go": "went", "take": "took",
                   "swing": "swung", "spin": "spun", "leap": "leapt", "make": "made", "sit": "sat",
                   "hold": "held", "throw": "threw", "spring": "sprang", "bend": "bent", "shift": "shifted"}
_DOUBLES = {"run", "hop", "step", "jog", "squat", "sit", "spin", "drop", "sidestep", "side step", "swivel"}


def _ing(verb: str) -> str:
    head, _, tail = verb.rpartition(" ")
    word = tail
    if verb in _DOUBLES and word[-1] not in "aeiouwy":
        word += word[-1]
    elif word.endswith("e") and not word.endswith(("ee", "ye")):
        word = word[:-1]
    return (head + " " if head else "") + word + "ing"


def _third(verb: str) -> str:
    head, _, word = verb.rpartition(" ")
    if verb == "do":
        word = "does"
    elif verb == "go":
        word = "goes"
    elif word.endswith(("s", "sh", "ch", "x")):
        word += "es"
    elif word.endswith("y") and word[-2:-1] not in "aeiou":
        word = word[:-1] + "ies"
    else:
        word += "s"
    return (head + " " if head else "") + word


def _past(verb: str) -> str:
    head, _, word = verb.rpartition(" ")
    if word in _IRREGULAR_PAST:
        word = _IRREGULAR_PAST[word]
    elif verb in _DOUBLES and word[-1] not in "aeiouwy":
        word += word[-1] + "ed"
    elif word.endswith("e"):
        word += "d"
    else:
        word += "ed"
    return (head + " " if head else "") + word


def _pick(rng: np.random.Generator, options: list[str]) -> str:
    return options[int(rng.integers(len(options)))]


def _complement(rng: np.random.Generator, template: str, action: str) -> str:
    side = _SIDE_OF.get(action)

    def fill(match: re.Match) -> str:
        slot = match.group(1)
        if slot == "bare" or (slot == "side" and ("hand" in template or "arm" in template)):
            return side
        if slot == "side":
            return _pick(rng, _SIDES[side])
        return _pick(rng, _SLOTS[slot])

    return re.sub(r"\{(\w+)\}", fill, template)


def rich_phrase(rng: np.random.Generator, action: str) -> str:
    """One sentence meaning `action`, drawn from the parts above."""
    if action not in FIXED:
        raise ValueError(f"unknown action {action!r}; choose from {list(FIXED)}")
    roll = rng.random()
    if roll < 0.05:
        return action
    if roll < 0.2:
        return _pick(rng, FIXED[action])
    verb, complements = _VERBS[action][int(rng.integers(len(_VERBS[action])))]
    rest = _complement(rng, _pick(rng, complements), action)
    form = int(rng.integers(6))
    subject = _pick(rng, SUBJECTS)
    if form == 0:
        words = [verb, rest]                                  # bare imperative
    elif form == 1:
        words = [_ing(verb), rest]                            # -ing fragment
    elif form == 2:
        words = [subject, _third(verb), rest]
    elif form == 3:
        words = [subject, "is" if subject not in ("they",) else "are", _ing(verb), rest]
    elif form == 4:
        words = [subject, _past(verb), rest]
    else:
        words = [subject, _pick(rng, ["starts to", "begins to", "wants to", "tries to"]), verb, rest]
    if rng.random() < 0.35:
        words.append(_pick(rng, ADVERBS))
    if rng.random() < 0.15:
        words.insert(0, _pick(rng, FILLERS_BEFORE))
    return " ".join(w for w in words if w)


def draw_phrase(rng: np.random.Generator, action: str, phrasing: str = "fixed") -> str:
    """A segment's text: one of the fixed phrasings (one rng draw, as the first corpus) or a rich sentence."""
    if phrasing == "fixed":
        return str(rng.choice(FIXED[action]))
    if phrasing == "rich":
        return rich_phrase(rng, action)
    raise ValueError(f"unknown phrasing {phrasing!r}; choose from {list(PHRASINGS)}")


def phrase_words(phrasing: str = "fixed") -> frozenset[str]:
    """Every word a corpus of this phrasing can put in a text (lower case)."""
    if phrasing not in PHRASINGS:
        raise ValueError(f"unknown phrasing {phrasing!r}; choose from {list(PHRASINGS)}")
    texts = [t for phrasings in FIXED.values() for t in phrasings] + list(FIXED)
    if phrasing == "rich":
        for action, verbs in _VERBS.items():
            for verb, complements in verbs:
                texts += [verb, _ing(verb), _third(verb), _past(verb)] + complements
        texts += [t for options in (*_SLOTS.values(), *_SIDES.values()) for t in options]
        texts += SUBJECTS + ADVERBS + FILLERS_BEFORE + ["is", "are", "starts to", "begins to", "wants to", "tries to"]
    return frozenset(w for text in texts for w in split_words(re.sub(r"\{\w+\}", " ", text)))


def split_words(text: str) -> list[str]:
    """Lower-case words of a text (letters, digits and apostrophes; hyphens split)."""
    return re.findall(r"[a-z0-9']+", text.lower())
