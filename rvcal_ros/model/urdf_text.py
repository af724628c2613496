"""
A URDF template's text, patched in place: every byte that rvcal does not change stays.

More in docs/modules.md, ``rvcal_ros/model/urdf_text.py``.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field

from ..errors import TextError

_NAME = re.compile(r'[^\s/>=<]+')
_SPACE = ' \t\r\n'


@dataclass
class Attr:
    name: str
    start: int              # first character of the value (after the quote)
    end: int                # index of the closing quote
    quote: str


@dataclass
class StartTag:
    name: str               # qualified name as written ('origin', 'xacro:include')
    start: int              # index of '<'
    end: int                # index after '>'
    attr_end: int           # index after the last attribute (or the name)
    empty: bool             # written as <name .../>
    attrs: dict = field(default_factory=dict)

    @property
    def localname(self) -> str:
        return self.name.rpartition(':')[2]


@dataclass
class EndTag:
    name: str
    start: int
    end: int


@dataclass
class Scan:
    text: str
    starts: list            # StartTag, document order
    ends: list              # EndTag, document order


def _find(text: str, what: str, i: int, where: int) -> int:
    j = text.find(what, i)
    if j < 0:
        raise TextError(f'unterminated markup at character {where} (no {what!r})')
    return j


def _skip_declaration(text: str, i: int) -> int:
    """Return the index after a ``<!...>`` declaration (DOCTYPE with an internal subset)."""
    depth, k, n = 0, i + 2, len(text)
    while k < n:
        c = text[k]
        if c in '"\'':
            k = _find(text, c, k + 1, i) + 1
            continue
        if text.startswith('<!--', k):
            k = _find(text, '-->', k + 4, k) + 3
            continue
        if text.startswith('<?', k):
            k = _find(text, '?>', k + 2, k) + 2
            continue
        if c == '[':
            depth += 1
        elif c == ']':
            depth -= 1
        elif c == '>' and depth <= 0:
            return k + 1
        k += 1
    raise TextError(f'unterminated declaration at character {i}')


def _skip_space(text: str, k: int) -> int:
    while k < len(text) and text[k] in _SPACE:
        k += 1
    return k


def _start_tag(text: str, i: int) -> StartTag:
    m = _NAME.match(text, i + 1)
    if not m:
        raise TextError(f'a start tag without a name at character {i}')
    tag = StartTag(m.group(), i, -1, m.end(), False)
    k = m.end()
    while True:
        k = _skip_space(text, k)
        if text.startswith('/>', k):
            tag.end, tag.empty = k + 2, True
            return tag
        if text.startswith('>', k):
            tag.end = k + 1
            return tag
        a = _NAME.match(text, k)
        if not a:
            raise TextError(f'unreadable attribute in <{tag.name}> at character {k}')
        k = _skip_space(text, a.end())
        if not text.startswith('=', k):
            raise TextError(f'attribute {a.group()!r} of <{tag.name}> has no value')
        k = _skip_space(text, k + 1)
        quote = text[k:k + 1]
        if quote not in ('"', "'"):
            raise TextError(f'attribute {a.group()!r} of <{tag.name}> is not quoted')
        close = _find(text, quote, k + 1, k)
        tag.attrs[a.group()] = Attr(a.group(), k + 1, close, quote)
        k = tag.attr_end = close + 1


def scan(text: str) -> Scan:
    """Return every start and end tag of an XML text, in document order."""
    starts, ends = [], []
    i = 0
    while True:
        i = text.find('<', i)
        if i < 0:
            return Scan(text, starts, ends)
        if text.startswith('<!--', i):
            i = _find(text, '-->', i + 4, i) + 3
        elif text.startswith('<![CDATA[', i):
            i = _find(text, ']]>', i + 9, i) + 3
        elif text.startswith('<?', i):
            i = _find(text, '?>', i + 2, i) + 2
        elif text.startswith('<!', i):
            i = _skip_declaration(text, i)
        elif text.startswith('</', i):
            m = _NAME.match(text, i + 2)
            j = _find(text, '>', i, i) + 1
            ends.append(EndTag(m.group() if m else '', i, j))
            i = j
        else:
            tag = _start_tag(text, i)
            starts.append(tag)
            i = tag.end


def locate(sc: Scan, elements: list) -> dict:
    """
    Map each lxml element (document order, the root first) to its start tag.

    The two lists must agree name by name; they do for anything lxml parsed without
    expanding entities (a DTD entity holding markup is not expanded).
    """
    from lxml import etree
    if len(elements) != len(sc.starts):
        raise TextError(f'the template\'s text has {len(sc.starts)} start tags but its XML '
                        f'{len(elements)} elements')
    out = {}
    for el, tag in zip(elements, sc.starts):
        if etree.QName(el).localname != tag.localname:
            raise TextError(f'the template\'s text and XML disagree at character '
                            f'{tag.start} (<{tag.name}> against '
                            f'<{etree.QName(el).localname}>)')
        out[el] = tag
    return out


# ===================================================================== layout of the text
def line_ending(text: str) -> str:
    """Return the template's line ending: CRLF when most line breaks are, else LF (or CR)."""
    crlf = text.count('\r\n')
    lf = text.count('\n') - crlf
    cr = text.count('\r') - crlf
    if crlf and crlf >= lf and crlf >= cr:
        return '\r\n'
    if cr > lf:
        return '\r'
    return '\n'


def line_start(text: str, i: int) -> int:
    """Index of the first character of the line holding index i."""
    return max(text.rfind('\n', 0, i), text.rfind('\r', 0, i)) + 1


def indent_before(text: str, i: int) -> str | None:
    """Return the whitespace from the start of i's line to i, or None if other text is there."""
    ls = line_start(text, i)
    ws = text[ls:i]
    return ws if ws.strip(_SPACE) == '' else None


@dataclass
class Edit:
    start: int
    end: int
    text: str


def apply(text: str, edits: list) -> str:
    """Apply non-overlapping edits (replace text[start:end]) to text."""
    out, pos = [], 0
    for e in sorted(edits, key=lambda e: (e.start, e.end)):
        if e.start < pos:
            raise TextError(f'overlapping edits at character {e.start}')
        out += [text[pos:e.start], e.text]
        pos = e.end
    out.append(text[pos:])
    return ''.join(out)


def set_attributes(text: str, tag: StartTag, values: dict) -> list:
    """
    Return the edits that give `tag` these attribute values (name -> text).

    An attribute the tag has gets its value replaced between its own quotes; one it
    lacks is appended after its last attribute, quoted as the tag's other attributes
    are. Values must not need escaping (numbers).
    """
    edits = []
    quote = next((a.quote for a in tag.attrs.values()), '"')
    added = []
    for name, value in values.items():
        a = tag.attrs.get(name)
        if a is not None:
            if text[a.start:a.end] != value:
                edits.append(Edit(a.start, a.end, value))
        else:
            added.append(f' {name}={quote}{value}{quote}')
    if added:
        edits.append(Edit(tag.attr_end, tag.attr_end, ''.join(added)))
    return edits
