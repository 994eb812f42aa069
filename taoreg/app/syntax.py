"""PETSc 3.18's syntax of options (PetscOptionsValidKey, PetscTokenFind in
src/sys/objects/options.c), and the error taoreg raises, before PETSc starts, for what PETSc
would refuse, crash on or misread (StartupError: one line naming the source).

- an option is '-' and a letter ('-1' and '-inf' are values, '-' alone is nothing); names
  ignore case;
- on the command line each argument is a word; a word that is not an option is the value
  of the option before it, and PETSc ignores a second one (taoreg refuses it: every word is
  an option or its one value);
- in an options file, one option per line: '-name' or '-name value', or 'alias -new -old';
  '#' starts a comment anywhere in a line (inside quotes too); tabs are spaces; a value
  with spaces is written in double quotes, which are only read around a whole value; the
  aliases of a file apply from its first line;
- PETSC_OPTIONS is read as a line of the command line whose words are split at spaces
  (double quotes around a whole word keep its spaces);
- -options_file FILE, -options_file_yaml FILE, -options_string_yaml TEXT, -prefix_push
  PREFIX and -prefix_pop may appear anywhere, also in a file; a pushed prefix is put before
  every option name until it is popped; a file name is relative to the current folder
  (also inside an options file), ${VAR} in it is the environment's VAR, and a file named
  *.yaml, *.yml, *.json or FILE:yaml, or beginning with '%YAML ' or '---', is YAML (a
  mapping of option names, nested mappings adding prefixes).

Nothing here imports PETSc.
"""
import re

# Options PETSc reads from the command line before anything else; their value is a truth value
# (and -help's, which taoreg takes for itself, may be 'intro').
PRECEDENT = ("-petsc_ci", "-options_monitor", "-options_monitor_cancel", "-skip_petscrc")
TRUE_WORDS = ("", "true", "yes", "1", "on")
FALSE_WORDS = ("false", "no", "0", "off")
# strtod's words: after '-', PETSc takes them for a number, not an option (PetscOptionsValidKey)
NUMBER_WORD = re.compile(r"(infinity|inf|nan(\([0-9A-Za-z_]*\))?)", re.I)


class StartupError(Exception):
    """What PETSc would refuse, crash on or misread, in one line naming where it is."""


def valid_key(word):
    """PetscOptionsValidKey: '-' (or '--') followed by a letter, and not a number such as -inf."""
    if not word or word[0] != "-":
        return False
    key = word[1:] if word[1:2] == "-" else word
    if len(key) < 2 or not (key[1].isascii() and key[1].isalpha()):
        return False
    number = NUMBER_WORD.match(key, 1)
    if number:
        after = key[number.end():number.end() + 1]
        if not (after == "_" or (after.isascii() and after.isalnum())):
            return False
    return True


def petsc_words(text):
    """text split as PetscTokenFind splits it at spaces: a word that begins with a double
    quote runs to the next one, quotes dropped (or to the end of text: then `closed` is
    False).  [(word, quoted, closed)]; a leading space gives an empty first word, as in PETSc."""
    words, i, n = [], 0, len(text)
    while i < n:
        quoted = text[i] == '"'
        start = i + 1 if quoted else i
        end = text.find('"' if quoted else " ", start)
        if end < 0:
            words.append((text[start:], quoted, not quoted))
            break
        words.append((text[start:end], quoted, True))
        i = end + 1
        while i < n and text[i] == " ":
            i += 1
    return words


def is_true(value):
    return value is None or value.lower() in TRUE_WORDS


def at(where, text):
    """A message about a place: 'options file run.opts, line 3: text' (the command line: text)."""
    return f"{where}: {text}" if where else text
