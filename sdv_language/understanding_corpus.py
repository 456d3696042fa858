"""The training language of the learned understanding model: any way a passenger might say
something to the car, each sentence with the reading it means (`reading.Reading`).

Written from English usage, the towns' vocabulary and the issue's list of what people say
(landmark-relative places, deictics, colloquial verbs, plurals and contractions, fillers and
corrections anywhere, keyboard and speech-recognition errors, casing and punctuation,
control intents, other languages), never from the held-out natural set
(`test/data/natural_instructions.tsv`), which no word list here may follow.

Every list of alternatives is split by a seeded hash: about 15% of its entries after the
first three (a list's commonest words, always trained on) are *validation wording* that
the training split never produces, so the validation split (`split="val"`) measures
wording the model has not seen; its confidence threshold is chosen there. Deterministic
per (split, seed, stream).

Pure: numpy only.
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .reading import ATTRIBUTES, Landmark, Reading, Step

HELD_FRACTION = 0.15
CORE = 3  # a list's first entries (its commonest words: "stop", "turn left") are always training wording

# ---------------------------------------------------------------- the lexicon
VERBS: dict[str, tuple[str, ...]] = {
    "LEFT": (
        "turn left",
        "take a left",
        "make a left",
        "go left",
        "hang a left",
        "swing left",
        "bear left",
        "hook a left",
        "head left",
        "veer left",
        "turn to the left",
        "make a left turn",
        "take the left",
        "take a left turn",
        "go to the left",
        "steer left",
        "hang left",
        "do a left",
        "pull a left",
        "turn off to the left",
        "head to the left",
        "swing a left",
        "cut left",
        "go left-hand",
        "turn lefthand",
        "left turn",
        "a left",
        "left",
    ),
    "RIGHT": (
        "turn right",
        "take a right",
        "make a right",
        "go right",
        "hang a right",
        "swing right",
        "bear right",
        "hook a right",
        "head right",
        "veer right",
        "turn to the right",
        "make a right turn",
        "take the right",
        "take a right turn",
        "go to the right",
        "steer right",
        "hang right",
        "do a right",
        "pull a right",
        "turn off to the right",
        "head to the right",
        "swing a right",
        "cut right",
        "go right-hand",
        "turn righthand",
        "right turn",
        "a right",
        "right",
    ),
    "STRAIGHT": (
        "go straight",
        "keep straight",
        "drive straight",
        "head straight",
        "continue straight",
        "straight on",
        "straight ahead",
        "go straight ahead",
        "keep going straight",
        "carry straight on",
        "go straight on",
        "go straight through",
        "drive straight through",
        "go through",
        "drive through",
        "pass straight through",
        "continue through",
        "carry on straight",
        "stay straight",
        "go across",
        "drive across",
        "cross straight over",
        "keep going forward",
        "continue ahead",
        "proceed straight",
        "keep on straight",
        "straight across",
        "straight through",
        "stay on this road through",
        "keep heading straight",
        "go straight across",
        "straight",
    ),
}
JUNCTION = (
    "junction",
    "intersection",
    "crossroads",
    "crossing",
    "corner",
    "cross street",
    "turn",
    "turning",
    "street",
    "road",
    "crossroad",
    "intersect",
)
JUNCTION_PLURAL = {
    "junction": "junctions",
    "intersection": "intersections",
    "crossroads": "crossroads",
    "crossing": "crossings",
    "corner": "corners",
    "cross street": "cross streets",
    "turn": "turns",
    "turning": "turnings",
    "street": "streets",
    "road": "roads",
    "crossroad": "crossroads",
    "intersect": "intersections",
}
LIGHT = (
    "light",
    "lights",
    "traffic light",
    "traffic lights",
    "signal",
    "signals",
    "stoplight",
    "stoplights",
    "traffic signal",
    "traffic signals",
    "red light",
    "stop light",
    "lights ahead",
    "set of lights",
)
AT = (
    "at",
    "at",
    "by",
    "on",
    "when you get to",
    "when you reach",
    "once you reach",
    "once you get to",
    "as you reach",
    "as soon as you get to",
    "when you come to",
    "upon reaching",
    "where you meet",
)
NEXT_PLACES = (
    "at the next {j}",
    "at the {j}",
    "at the next {j}",
    "at this {j}",
    "at the upcoming {j}",
    "at the coming {j}",
    "up ahead",
    "up here",
    "here",
    "coming up",
    "at the {j} ahead",
    "at the {j} coming up",
    "at the first {j}",
    "at the next one",
    "at this one",
    "at the {j} up ahead",
    "at the end of the road",
    "at the end of this street",
    "when you get to the {j}",
    "when you reach the next {j}",
    "once you get to the {j}",
    "as you come to the next {j}",
    "at the very next {j}",
    "just ahead",
    "in a moment",
    "shortly",
    "soon",
    "at the next chance",
    "at the next opportunity",
    "right here",
    "over here",
    "at the {j} in front of us",
    "where the road splits",
)
ORDINAL = {2: ("second", "2nd", "two"), 3: ("third", "3rd", "three")}
COUNTED_PLACES = (  # {o}: an ordinal word (second / third); {n}: a cardinal (two / three)
    "at the {o} {j}",
    "at the {o} {j} ahead",
    "{n} {js} from here",
    "{n} {js} down",
    "{n} {js} ahead",
    "after {n} {js}",
    "in {n} {js}",
    "at the {o} {j} from here",
    "{n} blocks down",
    "after {n} blocks",
    "at the {o} one",
    "at the {o} {j} you come to",
)
SKIP_2 = (  # the junction after the next
    "at the {j} after the next",
    "at the one after the next",
    "not at this {j} but the next one",
    "after the next {j}",
    "past the next {j}",
    "at the {j} after this one",
    "at the following {j}",
    "one {j} later",
    "at the {j} after that one",
)
SKIP_FORMS = (  # a skip said before the action: "{skip}, {action}" or "{skip} and {action} {there}"
    "skip the next {j}",
    "skip this {j}",
    "ignore the next {j}",
    "pass the next {j}",
    "go past the next {j}",
    "don't turn at the next {j}",
    "drive past this {j}",
    "let this {j} go",
    "miss the next {j}",
    "skip the first {j}",
    "pass the first {j}",
    "go by the next {j}",
)
SKIP_THERE = (
    "at the one after",
    "at the next one",
    "at the following one",
    "at the one after that",
    "at the second one",
    "there",
    "after it",
    "at the one after it",
)
SIDE_FORMS = (  # {o}: first / second / third; {side}: left / right
    "take the {o} {side}",
    "the {o} {side}",
    "{o} {side}",
    "make the {o} {side}",
    "take the {o} {side} turn",
    "turn {side} at the {o} opportunity",
    "take the {o} {j} on the {side}",
    "take the {o} {side}-hand {j}",
    "go {side} at the {o} chance",
    "take the {o} road on your {side}",
    "turn into the {o} street on the {side}",
    "hang the {o} {side}",
    "the {o} turning on the {side}",
    "it's the {o} {side}",
    "turn at the {o} {side}",
)
SIDE_FIRST = ("first", "next", "1st")
LANDMARK_PLACES = (
    "at the {d}",
    "by the {d}",
    "after you pass the {d}",
    "once you pass the {d}",
    "just after the {d}",
    "before you reach the {d}",
    "where the {d} is",
    "when you see the {d}",
    "next to the {d}",
    "at the corner with the {d}",
    "past the {d}",
    "in front of the {d}",
    "beside the {d}",
    "near the {d}",
    "at the junction with the {d}",
    "opposite the {d}",
    "at the {d} on the corner",
    "right after the {d}",
    "as you pass the {d}",
    "where you see the {d}",
    "at the {j} with the {d}",
    "at the {j} by the {d}",
    "just past the {d}",
    "once you see the {d}",
    "after the {d}",
    "from the {d}",
    "when you get to the {d}",
)
SIZE_WORDS = {
    "small": ("small", "little", "tiny", "smaller"),
    "big": ("big", "large", "huge", "bigger", "larger"),
    "tall": ("tall", "high", "taller", "towering"),
}
COLOR_WORDS = {
    "white": ("white",),
    "grey": ("grey", "gray"),
    "red": ("red",),
    "brown": ("brown",),
    "yellow": ("yellow",),
    "blue": ("blue",),
    "green": ("green",),
}
TEXTURE_WORDS = {
    "roofed": ("roofed", "with a roof", "with the roof"),
    "gallery": ("gallery", "with a gallery", "with the gallery"),
    "concrete": ("concrete",),
    "glassed": ("glassed", "glass", "glass-fronted", "glassy", "with glass walls"),
}
TYPE_WORDS = {
    "house": ("house", "home", "house", "cottage"),
    "building": ("building", "block", "building"),
    "garage": ("garage",),
    "gas station": ("gas station", "petrol station", "filling station", "service station"),
}
FOREIGN_COLORS = ("purple", "pink", "orange", "black", "golden", "silver", "turquoise", "beige", "violet")
UNKNOWN_PLACES = (
    "church",
    "school",
    "hospital",
    "park",
    "bank",
    "supermarket",
    "mall",
    "bridge",
    "roundabout",
    "river",
    "stadium",
    "post office",
    "pharmacy",
    "library",
    "cafe",
    "restaurant",
    "bakery",
    "train station",
    "airport",
    "museum",
    "tower",
    "mosque",
    "hotel",
    "cinema",
    "mcdonald's",
    "statue",
    "fountain",
    "pond",
    "big tree",
    "bus stop",
    "police station",
    "fire station",
    "temple",
    "castle",
    "windmill",
    "lighthouse",
    "pub",
    "bar",
    "market",
    "university",
    "office tower",
    "car wash",
    "motorway",
    "highway exit",
    "tunnel",
    "playground",
    "cathedral",
    "skyscraper",
    "barn",
    "farm",
    "zoo",
    "beach",
    "harbour",
    "factory",
    "parking lot",
    "shop",
)
IMPOSSIBLE = (
    "do a u-turn",
    "make a u-turn",
    "u-turn",
    "turn around",
    "turn back",
    "reverse",
    "back up",
    "go backwards",
    "drive backwards",
    "do a three-point turn",
    "drive onto the sidewalk",
    "go up on the pavement",
    "change lanes",
    "overtake the car ahead",
    "fly",
    "drift",
    "do a donut",
    "drive off the road",
    "jump the curb",
    "go the wrong way",
    "drive on the left side of the road",
    "do a handbrake turn",
    "spin around",
    "turn around and go back",
    "reverse into the driveway",
    "go back the way we came",
    "do a uey",
    "flip a u",
    "pull a u-turn",
    "drive through the building",
    "take the motorway",
    "go offroad",
    "drive up the stairs",
    "speed up to 200",
    "drive at full speed",
    "go over the hedge",
)
IMPOSSIBLE_PLACES = ("", " at the next junction", " here", " at the lights", " up ahead", " now", " please")
AMBIGUOUS = (
    "turn left or right",
    "left or right",
    "go left or right at the next junction",
    "turn at the next junction",
    "take a turn at the next intersection",
    "turn somewhere",
    "go whichever way",
    "left, right, whatever",
    "either way is fine",
    "you choose where to turn",
    "turn",
    "make a turn",
    "take a turn",
    "left or straight",
    "right or straight, I don't know",
    "turn one way or the other",
    "go the other way",
    "pick a direction",
    "maybe left, maybe right",
    "turn left, or was it right",
    "go left right",
    "whichever way you like",
    "any direction",
    "left and right",
    "turn both ways",
    "I'm not sure, left or right",
    "somewhere around here",
    "take some turn",
    "go some way at the junction",
    "turn at the corner",
)
NOT_INSTRUCTION = (
    "play some music",
    "what's the weather like",
    "how are you",
    "tell me a joke",
    "open the window",
    "turn on the radio",
    "turn up the volume",
    "turn the heat on",
    "turn off the air conditioning",
    "is it far",
    "how long until we arrive",
    "thank you",
    "hello",
    "good morning",
    "I'm hungry",
    "asdf",
    "call mom",
    "set the temperature to 20",
    "what time is it",
    "where are we",
    "nice car",
    "lol",
    "who are you",
    "what's your name",
    "I like this song",
    "roll down the windows",
    "turn the music down",
    "what is two plus two",
    "the sky is blue",
    "i had a long day",
    "are we there yet",
    "put on some jazz",
    "read my messages",
    "hi there",
    "good night",
    "123",
    "qwerty",
    "blah blah",
    "yes",
    "no",
    "maybe",
    "hmm",
    "ok",
    "test",
    "testing one two",
    "is this thing on",
    "can you hear me",
    "the weather is nice",
    "turn the lights on",
    "turn on the wipers",
    "turn the page",
    "left my phone at home",
    "right now I'm tired",
    "straight from work",
    "I left my keys",
    "that's right",
    "you're right",
    "all right then",
    "turn the fan up",
    "beep",
    "how much fuel do we have",
)
STOP = (
    "stop",
    "stop the car",
    "stop here",
    "pull over",
    "halt",
    "stop now",
    "brake",
    "emergency stop",
    "hit the brakes",
    "stop right here",
    "let me out here",
    "pull in here",
    "stop the vehicle",
    "whoa, stop",
    "stop immediately",
    "pull over here",
    "please stop",
    "stop, stop",
    "come to a stop",
    "pull over now",
    "stop over there",
    "bring the car to a stop",
    "stop the car now",
    "stop driving",
    "pull over to the side",
    "stop at the side of the road",
    "halt the car",
    "stop right now",
    "slam the brakes",
    "pull up here",
)
WAIT = (
    "wait",
    "hold on",
    "wait a moment",
    "wait here",
    "hang on",
    "hold it",
    "give me a second",
    "one moment",
    "wait a sec",
    "hold up",
    "pause",
    "stay here",
    "don't move",
    "wait a minute",
    "hold on a second",
    "just a moment",
    "wait for me",
    "stay put",
    "hang on a sec",
    "one second",
    "hold your horses",
    "wait, wait",
    "pause for a moment",
    "keep still",
    "hold there",
    "wait right here",
)
RESUME = (
    "go on",
    "continue",
    "carry on",
    "keep going",
    "go ahead",
    "drive on",
    "proceed",
    "resume",
    "ok go",
    "you can go now",
    "let's go",
    "move on",
    "off you go",
    "continue the route",
    "go again",
    "keep driving",
    "you may go",
    "start again",
    "get going",
    "on we go",
    "go go go",
    "resume the route",
    "drive again",
    "continue driving",
    "carry on driving",
    "move along",
    "let's get going",
    "go now",
    "okay, you can continue",
    "alright, keep going",
    "start moving",
    "back on the road",
)
CANCEL = (
    "cancel",
    "forget it",
    "never mind",
    "scratch that",
    "cancel that",
    "forget what I said",
    "ignore that",
    "cancel the route",
    "disregard that",
    "forget about it",
    "drop it",
    "abort",
    "cancel the instruction",
    "nevermind",
    "don't bother",
    "cancel everything",
    "forget the last instruction",
    "ignore what I said",
    "don't do that",
    "cancel my last request",
    "undo that",
    "scrap that",
    "belay that",
    "never mind that",
    "clear the route",
    "forget the turn",
    "call it off",
    "abort the turn",
)
NEGATION_FORMS = (  # a bare negation of {dir}
    "don't turn {side}",
    "do not turn {side}",
    "don't go {way}",
    "do not go {way}",
    "no {side} turn",
    "not {way}",
    "never turn {side}",
    "don't take the {side}",
    "avoid turning {side}",
    "no, not {way}",
    "don't make a {side}",
    "do not take a {side}",
    "no {way}",
    "not to the {side}",
    "don't you dare turn {side}",
    "please don't turn {side}",
    "i don't want to go {way}",
    "we shouldn't turn {side}",
    "no turning {side}",
    "do not go {way} at the next junction",
    "don't turn {side} at the next intersection",
    "don't take the next {side}",
    "not {way} here",
    "never go {way}",
    "skip the {side} turn",
)
STRAIGHT_NEGATIONS = (
    "don't go straight",
    "do not go straight on",
    "not straight",
    "don't continue straight",
    "no going straight",
    "do not drive straight through",
    "don't keep straight",
)
INSTEAD_FORMS = (  # a negation that says what to do instead: the reading is {action}
    "don't {wrong}, {action} {place}",
    "do not {wrong} {place}, {action}",
    "not {wrong_way}, {action}",
    "{action} {place}, not {wrong_way}",
    "{action} {place}, don't {wrong}",
    "instead of going {wrong_way}, {action} {place}",
    "no {wrong_way} turn {place}, {action}",
    "{place}, not {wrong_way} but {way}",
    "never {wrong} {place}, {action}",
    "rather than {wrong_way}, {action} {place}",
    "{action}, not {wrong_way}, {place}",
    "don't {wrong}, {action} instead",
    "{action} {place} instead of {wrong_way}",
    "not {wrong_way} but {way} {place}",
)
CORRECTION_MARKS = (
    "no",
    "sorry",
    "oops",
    "i mean",
    "i meant",
    "actually",
    "wait, no",
    "no wait",
    "scratch that",
    "correction",
    "my mistake",
    "sorry, i mean",
    "oops, i meant",
    "no no",
    "actually make that",
    "err no",
    "let me rephrase",
    "no, sorry",
    "i mean to say",
    "rather",
    "or rather",
    "wrong, i mean",
    "hmm no",
    "change that to",
)
CORRECTION_FORMS = (
    "{wrong_step}, {mark}, {way}",
    "{wrong_step}, {mark}, {step}",
    "{wrong_step}... {mark}, {action}",
    "{wrong_step}, {mark} {way}",
    "{wrong_step} - {mark} - {step}",
    "{wrong_action}, {mark}, {action} {place}",
    "{wrong_action}, {mark}, {way}, {place}",
    "{wrong_step}. {mark}. {step}",
)
THEN = (
    "then",
    "and then",
    "after that",
    "and",
    "afterwards",
    "and after that",
    "followed by",
    "next",
    "then at the next one",
    "and at the following one",
    "after which",
    "and later",
    "once you've done that",
    "then after that",
    "and next",
    "and once you're through",
    "and then at the one after",
)
PREFIX = (
    "please",
    "could you",
    "can you",
    "would you",
    "i'd like you to",
    "i want you to",
    "i need you to",
    "let's",
    "we need to",
    "we're going to",
    "you'll want to",
    "you should",
    "you need to",
    "we'll",
    "go ahead and",
    "if you could",
    "kindly",
    "would you please",
    "could you please",
    "you have to",
    "we have to",
    "you want to",
    "you're going to",
    "make sure you",
    "remember to",
    "i think we",
    "i think you should",
    "maybe",
    "perhaps",
    "i guess",
    "we want to",
    "now",
    "so",
    "okay so",
    "alright,",
    "ok,",
    "hey,",
    "hey car,",
    "car,",
    "driver,",
    "excuse me,",
    "sorry,",
    "um",
    "uh",
    "er",
    "erm",
    "hmm",
    "well",
    "oh",
    "so um",
    "okay um",
    "right so",
    "now then,",
    "listen,",
    "look,",
    "you know what,",
    "i'd say",
    "best to",
    "try to",
    "be sure to",
    "it's time to",
)
SUFFIX = (
    "please",
    "thanks",
    "thank you",
    "if you don't mind",
    "if you can",
    "ok",
    "okay",
    "alright",
    "for me",
    "thanks a lot",
    "cheers",
    "if possible",
    "when it's safe",
    "i think",
    "i guess",
    "i believe",
    "probably",
    "ok?",
    "alright?",
    "yeah",
    "you know",
    "mate",
    "buddy",
    "sir",
    "thank you very much",
    "please and thank you",
    "when you can",
    "now",
    "ta",
    "thx",
    "pls",
    "plz",
)
FILLERS = (
    "um",
    "uh",
    "er",
    "erm",
    "hmm",
    "like",
    "you know",
    "i mean",
    "so",
    "okay",
    "well",
    "uhh",
    "umm",
    "ah",
    "let me see",
    "let me think",
    "kind of",
    "sort of",
    "basically",
    "i think",
    "oh",
)

FOREIGN = {
    "de": {
        "dirs": ("links", "rechts", "geradeaus"),
        "forms": (
            "an der nächsten kreuzung {d} abbiegen",
            "bieg an der ampel {d} ab",
            "fahr {d}",
            "bitte {d} abbiegen",
            "nimm die zweite {d}",
            "an der kreuzung {d}",
            "fahren sie {d} weiter",
            "jetzt {d} abbiegen bitte",
            "halt hier an",
            "bitte anhalten",
            "weiterfahren",
            "warte kurz",
            "vergiss es",
            "danke, {d} abbiegen",
        ),
    },
    "es": {
        "dirs": ("a la izquierda", "a la derecha", "recto"),
        "forms": (
            "gira {d} en el próximo cruce",
            "dobla {d} en el semáforo",
            "sigue {d}",
            "por favor, gira {d}",
            "toma la segunda calle {d}",
            "en la esquina, gira {d}",
            "ve {d} en la intersección",
            "para aquí",
            "detente por favor",
            "sigue adelante",
            "espera un momento",
            "olvídalo",
            "gire {d} por favor",
        ),
    },
    "fr": {
        "dirs": ("à gauche", "à droite", "tout droit"),
        "forms": (
            "tourne {d} au prochain carrefour",
            "tournez {d} au feu",
            "continuez {d}",
            "prenez la deuxième {d}",
            "au croisement, allez {d}",
            "s'il vous plaît, tournez {d}",
            "va {d} à l'intersection",
            "arrêtez-vous ici",
            "arrête la voiture",
            "continue",
            "attends un peu",
            "laisse tomber",
            "merci, {d}",
        ),
    },
    "it": {
        "dirs": ("a sinistra", "a destra", "dritto"),
        "forms": (
            "gira {d} al prossimo incrocio",
            "svolta {d} al semaforo",
            "vai {d}",
            "prendi la seconda {d}",
            "all'incrocio, gira {d}",
            "per favore gira {d}",
            "continua {d}",
            "fermati qui",
            "accosta",
            "vai avanti",
            "aspetta un attimo",
            "lascia perdere",
            "grazie, gira {d}",
        ),
    },
    "pt": {
        "dirs": ("à esquerda", "à direita", "em frente"),
        "forms": (
            "vire {d} no próximo cruzamento",
            "vire {d} no semáforo",
            "siga {d}",
            "pegue a segunda {d}",
            "no cruzamento, vire {d}",
            "por favor, vire {d}",
            "vá {d}",
            "pare aqui",
            "encoste aqui",
            "continue",
            "espera um pouco",
            "esquece",
            "obrigado, vire {d}",
        ),
    },
    "nl": {
        "dirs": ("linksaf", "rechtsaf", "rechtdoor"),
        "forms": (
            "sla {d} bij de volgende kruising",
            "ga {d} bij het stoplicht",
            "rij {d}",
            "neem de tweede {d}",
            "bij de kruising {d}",
            "alsjeblieft {d} gaan",
            "stop hier",
            "ga verder",
            "wacht even",
            "laat maar",
        ),
    },
    "sv": {
        "dirs": ("vänster", "höger", "rakt fram"),
        "forms": (
            "sväng {d} vid nästa korsning",
            "sväng {d} vid trafikljuset",
            "kör {d}",
            "ta andra {d}",
            "stanna här",
            "fortsätt",
            "vänta lite",
            "glöm det",
        ),
    },
    "pl": {
        "dirs": ("w lewo", "w prawo", "prosto"),
        "forms": (
            "skręć {d} na następnym skrzyżowaniu",
            "skręć {d} na światłach",
            "jedź {d}",
            "proszę skręcić {d}",
            "zatrzymaj się tutaj",
            "jedź dalej",
            "poczekaj chwilę",
            "zapomnij",
        ),
    },
    "tr": {
        "dirs": ("sola", "sağa", "düz"),
        "forms": (
            "bir sonraki kavşakta {d} dön",
            "ışıklarda {d} dön",
            "{d} git",
            "lütfen {d} dönün",
            "burada dur",
            "devam et",
            "bekle",
        ),
    },
}
FOREIGN_POLITE = ("", "", "", "bitte ", "por favor ", "s'il te plaît ", "per favore ", "alsjeblieft ", "proszę ")

# speech recognition mistakes: a word as it is sometimes heard
HEARD = {
    "right": ("write", "rite", "wright", "ride"),
    "left": ("lift", "lest", "lef", "leff"),
    "straight": ("strait", "strate", "straigt"),
    "turn": ("tern", "torn", "turns"),
    "next": ("necks", "nex", "text"),
    "junction": ("junk shun", "junctin"),
    "intersection": ("inner section", "intersectin"),
    "lights": ("lice", "likes"),
    "stop": ("stob", "stap"),
}
KEYBOARD = [
    "qwertyuiop",
    "asdfghjkl",
    "zxcvbnm",
]


def _hash(text: str, seed: int) -> float:
    h = hashlib.sha256(f"{seed}|{text}".encode()).digest()
    return int.from_bytes(h[:8], "big") / 2**64


@dataclass
class Picker:
    """Picks from a list of alternatives, the split's share of them: training wording in
    'train'; in 'val' a held-out alternative where the list has one, half the time."""

    split: str
    seed: int
    rng: np.random.Generator
    held_used: bool = False

    def __call__(self, options: Sequence[str]) -> str:
        opts = list(options)
        held = [o for o in opts[CORE:] if _hash(o, self.seed) < HELD_FRACTION]
        train = [o for o in opts if o not in held]
        if self.split == "val" and held and self.rng.random() < 0.5:
            self.held_used = True
            return held[int(self.rng.integers(len(held)))]
        return train[int(self.rng.integers(len(train)))]

    def choice(self, options: Sequence[str]) -> str:
        """A label, not wording: any of the options, in either split."""
        return options[int(self.rng.integers(len(options)))]

    def chance(self, p: float) -> bool:
        return bool(self.rng.random() < p)

    def integer(self, n: int) -> int:
        return int(self.rng.integers(n))


# ---------------------------------------------------------------- places and steps
def _landmark(p: Picker) -> tuple[Landmark, str]:
    """A building the towns can have and the words a passenger says for it."""
    kind = p.choice(tuple(TYPE_WORDS))
    if kind == "gas station":
        return Landmark(type="gas station"), p(TYPE_WORDS[kind])
    size = p.choice(tuple(SIZE_WORDS)) if p.chance(0.75) else ""
    color = p.choice(tuple(COLOR_WORDS)) if p.chance(0.85) else ""
    texture = p.choice(tuple(TEXTURE_WORDS)) if p.chance(0.45) else ""
    noun = p(TYPE_WORDS[kind])
    sw = p(SIZE_WORDS[size]) if size else ""
    cw = p(COLOR_WORDS[color]) if color else ""
    tw = p(TEXTURE_WORDS[texture]) if texture else ""
    pre_texture = tw and not tw.startswith("with")
    form = p.integer(6)
    if form == 5 and cw and not sw:  # "the house that is red"
        words = f"{tw + ' ' if pre_texture else ''}{noun} that is {cw}"
        if tw and not pre_texture:
            words += f" {tw}"
    elif form == 4 and cw and texture == "roofed":  # "red-roofed house"
        words = " ".join(w for w in (sw, f"{cw}-roofed", noun) if w)
    elif form == 3 and sw and cw:  # "big house, the red one"
        words = f"{sw} {noun}, the {cw} one"
        if tw:
            words = f"{sw} {tw if pre_texture else ''} {noun}, the {cw} one".replace("  ", " ")
    else:
        words = " ".join(w for w in (sw, cw, tw if pre_texture else "", noun) if w)
        if tw and not pre_texture:
            words += f" {tw}"
    return Landmark(size, color, texture, kind), words


def _unknown_landmark(p: Picker) -> str:
    if p.chance(0.3):
        c = p(FOREIGN_COLORS)
        return f"{c} {p(('house', 'building', 'garage'))}"
    return p(UNKNOWN_PLACES)


def _place(p: Picker, action: str, first: bool, light_ok: bool = True) -> tuple[Step, str]:
    """A step's place for `action` and its words (which may be empty: "turn left")."""
    r = p.rng.random()
    j = p(JUNCTION)
    if r < 0.30:
        words = "" if p.chance(0.12) else p(NEXT_PLACES).format(j=j)
        return Step(action, "next"), words
    if r < 0.40 and light_ok:
        light = p(LIGHT)
        form = p(
            (
                "at the {l}",
                "at the next {l}",
                "when you get to the {l}",
                "once you reach the {l}",
                "by the {l}",
                "at these {l}",
                "at the {l} up ahead",
                "when the {l} come up",
                "as you reach the {l}",
            )
        )
        return Step(action, "light"), form.format(l=light)
    if r < 0.52:
        n = 2 if p.chance(0.65) else 3
        if n == 2 and p.chance(0.3):
            return Step(action, "junction", 2), p(SKIP_2).format(j=j)
        form = p(COUNTED_PLACES)
        return Step(action, "junction", n), form.format(o=p(ORDINAL[n][:2]), n=ORDINAL[n][2], j=j, js=JUNCTION_PLURAL[j])
    if r < 0.62 and action != "STRAIGHT":
        return Step(action, "side", 1 + p.integer(3)), ""  # words come from SIDE_FORMS
    landmark, words = _landmark(p)
    return Step(action, "landmark", landmark=landmark), p(LANDMARK_PLACES).format(d=words, j=j)


def _say_step(p: Picker, step: Step, words: str) -> str:
    """The words of one step: an action and its place, in either order."""
    way = step.action.lower()
    if step.place == "side":
        o = p(SIDE_FIRST) if step.count == 1 else p(ORDINAL[step.count][:2])
        return p(SIDE_FORMS).format(o=o, side=way, j=p(JUNCTION))
    act = p(VERBS[step.action])
    if not words:
        return act
    order = p.rng.random()
    if order < 0.6:
        return f"{act} {words}"
    if order < 0.92:
        return f"{words}, {act}" if p.chance(0.7) else f"{words} {act}"
    return f"{words} you {p(('should', 'want to', 'need to', 'have to', 'can'))} {act}"


def _skip_step(p: Picker, action: str) -> tuple[Step, str] | None:
    """ "skip the next junction and turn left at the one after" (the second junction)."""
    if p.chance(0.85):
        return None
    j = p(JUNCTION)
    skip = p(SKIP_FORMS).format(j=j)
    act = p(VERBS[action])
    joint = p((" and ", ", then ", ", ", " then "))
    return Step(action, "junction", 2), f"{skip}{joint}{act} {p(SKIP_THERE)}"


def _one_step(p: Picker, first: bool = True) -> tuple[Step, str]:
    action = p.choice(("LEFT", "RIGHT", "STRAIGHT"))
    if (s := _skip_step(p, action)) is not None:
        return s
    step, words = _place(p, action, first)
    return step, _say_step(p, step, words)


# ---------------------------------------------------------------- whole sentences
def _dress(p: Picker, text: str, polite: float = 0.35) -> str:
    """Politeness, hesitation and fillers around and inside a sentence."""
    if p.chance(polite):
        text = f"{p(PREFIX)} {text}"
    if p.chance(polite * 0.7):
        sep = p((" ", ", ", " "))
        text = f"{text}{sep}{p(SUFFIX)}"
    if p.chance(0.12):
        words = text.split()
        k = p.integer(len(words) + 1)
        text = " ".join(words[:k] + [p(FILLERS) + p(("", ",", "..."))] + words[k:])
    return text


def _instruction(p: Picker) -> tuple[str, Reading]:
    n = 1 if p.chance(0.62) else (2 if p.chance(0.88) else 3)
    steps, parts = [], []
    for k in range(n):
        s, words = _one_step(p, first=(k == 0))
        if k > 0 and s.place in ("junction", "side") and p.chance(0.4):
            # "then another left", "and then the next right": counted from the step before
            s = Step(s.action, "next")
            words = p(
                (
                    "another {w}",
                    "the next {w}",
                    "{v} at the next one",
                    "{v} again",
                    "{v} after that",
                    "{v} at the one after",
                    "{v}",
                )
            ).format(w=s.action.lower(), v=p(VERBS[s.action]))
        steps.append(s)
        parts.append(words)
    text = parts[0]
    for w in parts[1:]:
        text += p((", ", " ", ". ", ", ")) + p(THEN) + " " + w
    return _dress(p, text), Reading("instruction", tuple(steps))


def _other(action: str, p: Picker) -> str:
    return p.choice(tuple(a for a in ("LEFT", "RIGHT", "STRAIGHT") if a != action))


def _place_not_side(p: Picker, action: str) -> tuple[Step, str]:
    """A place said with words (a side count has none of its own: the next junction instead)."""
    step, place = _place(p, action, True)
    if step.place == "side":
        step, place = Step(action, "next"), p(NEXT_PLACES).format(j=p(JUNCTION))
    return step, place


def _instead(p: Picker) -> tuple[str, Reading]:
    """ "don't turn left, turn right at the next junction": the reading is what to do."""
    action = p.choice(("LEFT", "RIGHT", "STRAIGHT"))
    wrong = _other(action, p)
    step, place = _place_not_side(p, action)
    form = p(INSTEAD_FORMS)
    text = form.format(
        wrong=p(VERBS[wrong][:12]), wrong_way=wrong.lower(), action=p(VERBS[action]), way=action.lower(), place=place
    )
    return _dress(p, re.sub(r"\s+", " ", text).replace(" ,", ",").strip(" ,")), Reading("instruction", (step,))


def _correction(p: Picker) -> tuple[str, Reading]:
    """ "turn right at the red house, oops, I meant left": the corrected way and, unless the
    correction names its own, the first place."""
    action = p.choice(("LEFT", "RIGHT", "STRAIGHT"))
    wrong = _other(action, p)
    step, place = _place_not_side(p, action)
    form = p(CORRECTION_FORMS)
    wrong_step = _say_step(p, Step(wrong, step.place, step.count, step.landmark), place)
    text = form.format(
        wrong_step=wrong_step,
        mark=p(CORRECTION_MARKS),
        way=action.lower(),
        step=_say_step(p, step, place),
        action=p(VERBS[action]),
        wrong_action=p(VERBS[wrong]),
        place=place,
    )
    if p.chance(0.25):  # the place corrected, not the way: "at the next, er, the second junction"
        n = 2 + p.integer(2)
        j = p(JUNCTION)
        first = p(("the next", "the first", "this"))
        o = p(ORDINAL[n][:2])
        text = f"{p(VERBS[action])} at {first} {j}, {p(CORRECTION_MARKS)}, the {o} {j}"
        step = Step(action, "junction", n)
    return _dress(p, re.sub(r"\s+", " ", text).strip(" ,"), 0.2), Reading("instruction", (step,))


def _negation(p: Picker) -> tuple[str, Reading]:
    action = p.choice(("LEFT", "RIGHT", "LEFT", "RIGHT", "STRAIGHT"))
    if action == "STRAIGHT":
        text = p(STRAIGHT_NEGATIONS)
    else:
        text = p(NEGATION_FORMS).format(side=action.lower(), way=action.lower())
    return _dress(p, text, 0.25), Reading("negation", negated=(action,))


def _intent(p: Picker) -> tuple[str, Reading]:
    kind = p.choice(("stop", "stop", "wait", "resume", "cancel"))
    table = {"stop": STOP, "wait": WAIT, "resume": RESUME, "cancel": CANCEL}[kind]
    return _dress(p, p(table), 0.3), Reading(kind)


def _refusal(p: Picker) -> tuple[str, Reading]:
    kind = p.choice(("impossible", "unknown_place", "ambiguous", "not_instruction", "not_english", "not_english"))
    if kind == "impossible":
        text = p(IMPOSSIBLE) + p(IMPOSSIBLE_PLACES)
    elif kind == "unknown_place":
        place = p(LANDMARK_PLACES).format(d=_unknown_landmark(p), j=p(JUNCTION))
        text = _say_step(p, Step(p.choice(("LEFT", "RIGHT", "STRAIGHT")), "landmark"), place)
    elif kind == "ambiguous":
        text = p(AMBIGUOUS)
    elif kind == "not_instruction":
        text = p(NOT_INSTRUCTION)
    else:
        lang = FOREIGN[p.choice(tuple(FOREIGN))]
        text = p(FOREIGN_POLITE) + p(lang["forms"]).format(d=p(lang["dirs"]))
    return _dress(p, text, 0.2 if kind in ("impossible", "unknown_place", "ambiguous") else 0.0), Reading(kind)


# ---------------------------------------------------------------- noise
def _typo(word: str, p: Picker) -> str:
    if len(word) < 3 or not word.isalpha():
        return word
    if word in HEARD and p.chance(0.5):
        return p(HEARD[word])
    i = p.integer(len(word))
    op = p.integer(4)
    if op == 0:  # a neighbouring key
        for row in KEYBOARD:
            if (k := row.find(word[i])) >= 0:
                near = row[max(k - 1, 0) : k + 2].replace(word[i], "")
                return word[:i] + near[p.integer(len(near))] + word[i + 1 :]
        return word
    if op == 1:
        return word[:i] + word[i + 1 :]
    if op == 2 and i < len(word) - 1:
        return word[:i] + word[i + 1] + word[i] + word[i + 2 :]
    return word[:i] + word[i] + word[i:]


def _noise(p: Picker, text: str, kind: str) -> str:
    """Typos, mis-hearings, casing and punctuation (never on a foreign sentence's letters)."""
    if kind != "not_english" and p.chance(0.22):
        words = text.split(" ")
        for _ in range(1 + int(p.chance(0.25))):
            k = p.integer(len(words))
            words[k] = _typo(words[k], p)
        text = " ".join(words)
    r = p.rng.random()
    if r < 0.12:
        text = text.upper()
    elif r < 0.3:
        text = text[:1].upper() + text[1:]
    elif r < 0.36:
        text = text.title()
    if p.chance(0.3):
        text += p(("!", ".", "?", "...", "!!", " ."))
    if p.chance(0.08):
        text = text.replace(",", "")
    if p.chance(0.05):
        text = text.replace("'", "")
    return text


# contractions people write and the forms they come from, both ways
_CONTRACT = (
    ("do not", "don't"),
    ("it is", "it's"),
    ("let us", "let's"),
    ("you will", "you'll"),
    ("we are", "we're"),
    ("i would", "i'd"),
    ("we will", "we'll"),
    ("you are", "you're"),
)


def _contract(p: Picker, text: str) -> str:
    for full, short in _CONTRACT:
        if p.chance(0.5):
            text = text.replace(full, short) if p.chance(0.5) else text.replace(short, full)
    return text


MIX = (  # the share of each sort of sentence
    (_instruction, 0.52),
    (_instead, 0.06),
    (_correction, 0.07),
    (_negation, 0.06),
    (_intent, 0.13),
    (_refusal, 0.16),
)


def sample(p: Picker) -> tuple[str, Reading]:
    r, acc = p.rng.random(), 0.0
    make = MIX[-1][0]
    for maker, share in MIX:
        acc += share
        if r < acc:
            make = maker
            break
    text, reading = make(p)
    text = _contract(p, text)
    return _noise(p, re.sub(r"\s+", " ", text).strip(), reading.kind), reading


# The grammar's held-out phrasing (grammar.HELDOUT_*: what the benchmark's phrasing suite
# says in its held-out row) is never produced, in either split, so that row measures
# wording the learned judge has never seen, as it does for the policies.
RESERVED = re.compile(
    r"\b(?:hang a (?:left|right)|go (?:left|right)|continue straight|go straight ahead|carry on ahead|go through"
    r"|next crossing|traffic lights?|once you get to|when you see the|make the (?:first|second|third|1st|2nd|3rd|next) "
    r"(?:left|right)|afterwards|by the)\b"
)


def reserved(text: str) -> bool:
    """True when the text uses the grammar's held-out phrasing (never generated here)."""
    return RESERVED.search(text.lower()) is not None


def corpus(n: int, split: str = "train", seed: int = 0, stream: int = 0) -> list[tuple[str, Reading, bool]]:
    """n sentences of one split: (text, reading, held-out wording used). The split's lists are
    fixed by `seed`; the sentences by (split, seed, stream): stream 0 of 'val' chooses the
    confidence threshold, stream 1 reports on sentences that choice never saw."""
    if split not in ("train", "val"):
        raise ValueError(f"unknown split {split!r}; choose train or val")
    rng = np.random.default_rng([seed, 0 if split == "train" else 1, stream])
    out: list[tuple[str, Reading, bool]] = []
    while len(out) < n:
        p = Picker(split, seed, rng)
        text, reading = sample(p)
        if not reserved(text):
            out.append((text, reading, p.held_used))
    return out


def attribute_index(name: str, word: str) -> int:
    return ATTRIBUTES[name].index(word)
