"""Instruction rewrites of the ``language`` perturbation, offline and rule-based.

LIBERO-Plus's "Language Instructions" category rewrites each task's instruction with an LLM: verbs and object names
replaced by synonyms or descriptions ("grasp the dark-hued rounded container ..."), the command phrased as a request
("could you put the black bowl on the plate for me"), and irrelevant context added ("the table setting isn't quite
right, please ..."). Here the same three kinds of rewrite come from small fixed tables, so that no model is needed and
a rewrite is reproducible: every listed verb or noun is replaced with probability ``severity``, the command is wrapped
in a request with probability ``severity``, one context sentence is put before it from severity 1/3 and a second after
it from 2/3. Colours, positions and relations are never replaced, so the rewrite still describes the same objects and
the same goal.
"""

import re

SYNONYMS = {
    # verbs
    "pick up": ("grasp", "lift", "grab"),
    "put": ("place", "set", "move"),
    "place": ("put", "set", "position"),
    "open": ("pull open",),
    "close": ("shut",),
    "turn on": ("switch on",),
    "turn off": ("switch off",),
    "push": ("slide", "shove"),
    "stack": ("pile",),
    # LIBERO's objects
    "bowl": ("rounded container", "vessel"),
    "plate": ("flat dish", "serving dish"),
    "ramekin": ("small ceramic dish",),
    "mug": ("cup",),
    "cabinet": ("cupboard",),
    "stove": ("cooktop", "burner"),
    "book": ("volume",),
    "caddy": ("organizer",),
    "basket": ("wicker basket",),
    # the built-in task's
    "block": ("cube", "brick"),
    "pad": ("mat", "tile"),
    "square": ("patch",),
    "target": ("goal area",),
}
REQUESTS = ("please {}", "could you {} for me", "would you {} now", "i need you to {}")
CONTEXT = (
    "the table setting is not quite right.",
    "let us tidy up this workspace.",
    "someone left things out of place earlier.",
    "the lights in the room are a little dim today.",
    "there is a cup of coffee cooling somewhere nearby.",
    "this is the next of today's chores.",
)
_PATTERN = re.compile(
    r"\b(" + "|".join(sorted(map(re.escape, SYNONYMS), key=len, reverse=True)) + r")\b", re.IGNORECASE
)


def rewrite(instruction: str, severity: float, rng) -> str:
    """`instruction` rewritten at `severity` (0: unchanged). Every random choice is drawn whatever the severity, so a
    stronger rewrite of the same draw keeps every change of a weaker one."""
    n = len(_PATTERN.findall(instruction))
    draws, picks = iter(rng.uniform(size=n)), iter(rng.integers(0, 6, size=n))

    def substitute(match):
        word, options = match.group(1), SYNONYMS[match.group(1).lower()]
        return options[next(picks) % len(options)] if next(draws) < severity else word

    text = _PATTERN.sub(substitute, instruction)
    wrap, request = rng.uniform(), REQUESTS[rng.integers(len(REQUESTS))]
    before, after = rng.choice(len(CONTEXT), size=2, replace=False)
    if wrap < severity:
        text = request.format(text)
    if severity >= 1 / 3:
        text = f"{CONTEXT[before]} {text}"
    if severity >= 2 / 3:
        text = f"{text}. {CONTEXT[after]}"
    return text
