"""Everything PETSc reads into its options database at its start, read here first, as
PETSc 3.18 reads it (PetscOptionsInsert in src/sys/objects/options.c): ~/.petscrc,
./.petscrc and ./petscrc (unless -skip_petscrc), PETSC_OPTIONS, PETSC_OPTIONS_YAML, then
the command line with every options file it names (the syntax: taoreg.app.syntax).  What
PETSc would refuse with a page of diagnostics, crash on, or silently misread is refused
here in one line naming the file and line (StartupError).  Nothing here imports PETSc.
"""
import os
import re
import socket

from ..errors import printable as shown  # (taoreg.app.options would import PETSc)
from .syntax import FALSE_WORDS, PRECEDENT, TRUE_WORDS, StartupError, at, is_true, petsc_words, valid_key

MAX_DEPTH = 10
# PETSc 3.18's limits (src/sys/objects/options.c, petscsys.h)
MAX_PREFIXES = 25
MAX_ALIASES = 25
MAX_OPTIONS = 512
MAX_PATH = 4096
# PetscStrreplace's own names in a file name; any other ${VAR} comes from the environment.
# (PETSC_ARCH, PETSC_DIR and PETSC_LIB_DIR are PETSc's build's: the environment's are a guess)
PETSC_NAMES = {"PETSC_ARCH": lambda env: env.get("PETSC_ARCH", ""),
               "PETSC_DIR": lambda env: env.get("PETSC_DIR", ""),
               "PETSC_LIB_DIR": lambda env: env.get("PETSC_LIB_DIR", ""),
               "DISPLAY": lambda env: env.get("DISPLAY", ""),
               "HOMEDIRECTORY": lambda env: env.get("HOME", ""),
               "WORKINGDIRECTORY": lambda env: os.getcwd(),
               "USERNAME": lambda env: env.get("USER", ""),
               "HOSTNAME": lambda env: socket.gethostname()}


class OptionsReader:
    """Reads the sources of PETSc's options database as PETSc 3.18 does, refusing what it
    would refuse, crash on or misread (StartupError, one line naming the source).

    names: {lower-case name: (name, value, where)} of every option given, with the pushed
    prefixes and the aliases applied, as PETSc stores them."""

    def __init__(self, environ=None):
        self.environ = os.environ if environ is None else environ
        self.prefixes = []  # (prefix, where it was pushed)
        self.aliases = {}  # lower-case alias -> the option it stands for (names without '-')
        self.names = {}
        self.files = []  # the options files being read, outermost first

    # ------------------------------------------------------------ one option
    def set(self, key, value, where):
        """PetscOptionsSetValue: the name with the pushed prefixes, through the aliases."""
        if key.startswith("--"):
            raise StartupError(at(where, f"'{shown(key)}' has two dashes: PETSc would store it as "
                                         f"'{shown(key[1:])}', which nothing reads; write {shown(key[1:])}"))
        name = "".join(p for p, _ in self.prefixes) + key[1:]
        name = self.aliases.get(name.lower(), name)
        self.names[name.lower()] = (name, value, where)
        if len(self.names) > MAX_OPTIONS - 12:  # PETSc holds 512; taoreg and PETSc set a few
            raise StartupError(at(where, f"more than {MAX_OPTIONS - 12} options: PETSc's database holds "
                                         f"{MAX_OPTIONS} in all"))

    def push(self, prefix, where):
        """PetscOptionsPrefixPush."""
        if prefix is None or prefix == "":
            raise StartupError(at(where, "-prefix_push needs a prefix (e.g. -prefix_push elast_)"))
        if len(self.prefixes) >= MAX_PREFIXES:
            raise StartupError(at(where, f"more than {MAX_PREFIXES} prefixes pushed (-prefix_push) at once"))
        if not (valid_key("-" + prefix) or (self.prefixes and prefix[0].isdigit())) or prefix.startswith("-"):
            raise StartupError(at(where, f"-prefix_push '{shown(prefix)}': a prefix begins with a letter "
                                         f"and has no leading '-' (e.g. elast_)"))
        self.prefixes.append((prefix, where))

    def pop(self, where):
        """PetscOptionsPrefixPop."""
        if not self.prefixes:
            raise StartupError(at(where, "-prefix_pop without a -prefix_push before it"))
        self.prefixes.pop()

    # ------------------------------------------------------------ words
    def words(self, words, where, file_words=False):
        """Options from a list of words, as PETSc reads the command line (PetscOptionsInsertArgs)
        or a string (PetscOptionsInsertString: PETSC_OPTIONS, or with file_words the words of
        an options file's lines, whose values may begin with '-').  where(i): where word i
        is, for messages.  Every word must be an option or the one value of the option
        before it."""
        i, n = 0, len(words)
        last = None  # the option and value before word i, for a stray word's message
        while i < n:
            word = words[i]
            if not valid_key(word):
                raise self.stray(word, last, where(i), file_words)
            lower = word.lower()
            following = words[i + 1] if i + 1 < n else None
            has_value = following is not None and not valid_key(following)
            if lower in ("-options_file", "-options_file_yaml", "-options_string_yaml", "-prefix_push"):
                # the command line also refuses a value that starts with '-' (PETSc's check)
                if following is None or (not file_words and following.startswith("-")) or valid_key(following):
                    what = {"-prefix_push": "a prefix", "-options_string_yaml": "a YAML text"}.get(lower, "a file name")
                    raise StartupError(at(where(i), f"{word} needs {what}"))
                if lower == "-options_file":
                    self.options_file(following, where(i + 1))
                elif lower == "-options_file_yaml":
                    self.yaml_file(following, where(i + 1))
                elif lower == "-options_string_yaml":
                    self.yaml_text(following, at(where(i + 1), "-options_string_yaml"))
                else:
                    self.push(following, where(i + 1))
                last = (word, following)
                i += 2
            elif lower == "-prefix_pop":
                self.pop(where(i))
                if has_value:
                    raise StartupError(at(where(i + 1), f"-prefix_pop takes no value (found '{shown(following)}')"))
                last = (word, None)
                i += 1
            else:
                self.set(word, following if has_value else None, where(i))
                last = (word, following if has_value else None)
                i += 2 if has_value else 1
        return self

    @staticmethod
    def stray(word, last, where, in_file):
        """The error for a word that is neither an option nor the value of the one before it."""
        if last is None:
            return StartupError(at(where, f"unexpected word '{shown(word)}': expected an option (-name value)"))
        option, value = last
        before = f"{option} {shown(value)}" if value is not None else option
        if option.lower().startswith(("-options_file", "-options_string")):
            hint = "each file is given with its own " + option
        elif value is not None and all(re.fullmatch(r"[-+]?\d[\d.eE:+-]*", w) for w in (value, word)):
            hint = f"write a list as one word: {shown(value)},{shown(word)}"
        else:
            hint = f"a value with spaces goes in {'double quotes' if in_file else 'quotes'}"
        return StartupError(at(where, f"unexpected word '{shown(word)}' after {before}: an option takes "
                                      f"one value ({hint})"))

    def command_line(self, args):
        """The arguments after the program's name (petsc4py drops the empty ones)."""
        args = [a for a in args if a]
        if args and not valid_key(args[0]) and not args[0].startswith("-"):
            raise StartupError(f"unexpected argument '{shown(args[0])}': arguments are options (-name value); "
                               f"an options file is given as -options_file FILE")
        for i, a in enumerate(args):
            if a.lower() in PRECEDENT and i + 1 < len(args) and args[i + 1][:1] != "-":
                if args[i + 1].lower() not in TRUE_WORDS + FALSE_WORDS:
                    raise StartupError(f"{a} '{shown(args[i + 1])}': PETSc reads it before anything else, and as "
                                       f"true or false")
        return self.words(args, lambda i: "", file_words=False)

    def environment(self):
        """PETSC_OPTIONS (a string of options) and PETSC_OPTIONS_YAML."""
        environ = self.environ
        text = environ.get("PETSC_OPTIONS")
        if text:
            words = [w for w, _, _ in petsc_words(text)]
            if words and words[0] == "":
                words = words[1:]
            self.words([w for w in words if w != ""], lambda i: "PETSC_OPTIONS")
        if environ.get("PETSC_OPTIONS_YAML"):
            self.yaml_text(environ["PETSC_OPTIONS_YAML"], "PETSC_OPTIONS_YAML")
        return self

    def finish(self):
        """After every source: a prefix still pushed would be put before the options taoreg
        sets itself."""
        if self.prefixes:
            prefix, pushed = self.prefixes[-1]
            raise StartupError(f"{pushed}: -prefix_push {shown(prefix)} is never popped; end it with -prefix_pop "
                               f"(PETSc would put it before every option set afterwards, also by taoreg)")
        return self

    # ------------------------------------------------------------ files
    def file_name(self, name, where):
        """The file PETSc opens for a name (PetscStrreplace, PetscFixFilename)."""
        if len(name) >= MAX_PATH:
            raise StartupError(at(where, f"the file name is longer than PETSc's {MAX_PATH - 1} characters"))
        out = name
        for key, value in PETSC_NAMES.items():
            if "${" + key + "}" in out:
                out = out.replace("${" + key + "}", value(self.environ))
        while "${" in out:
            start = out.index("${")
            end = out.find("}", start)
            if end < 0:
                raise StartupError(at(where, f"'{shown(name)}' has '${{' without its '}}' (PETSc would crash)"))
            var = out[start + 2:end]
            if var not in self.environ:
                raise StartupError(at(where, f"'{shown(name)}' names ${{{shown(var)}}}, which is not set in the "
                                             f"environment"))
            out = out[:start] + self.environ[var] + out[end + 1:]
            if len(out) >= MAX_PATH:  # PETSc truncates it there, and a value naming itself never ends
                raise StartupError(at(where, f"'{shown(name)}' expands to more than PETSc's {MAX_PATH - 1} "
                                             f"characters (does ${{{shown(var)}}} name itself?)"))
        return out.replace("\\", "/")

    def text_of(self, path, label):
        """The file's text, or a StartupError saying why PETSc could not read it."""
        if os.path.isdir(path):
            raise StartupError(f"{label} is a folder, not a file")
        if not os.path.isfile(path):
            raise StartupError(f"{label} does not exist")
        try:
            with open(path, "rb") as fh:
                data = fh.read()
        except OSError as exc:
            raise StartupError(f"cannot read {label}: {exc.strerror}") from None
        try:
            return data.decode("utf-8")
        except UnicodeDecodeError:
            raise StartupError(f"{label} is not text (it has bytes that are not UTF-8)") from None

    def nested(self, name, where, what):
        """The file a name in an options file or on the command line stands for, checked:
        PETSc reads a relative name from the current folder, also inside another file."""
        path = self.file_name(name, where)
        label = f"{what} {shown(path, None)}"
        if self.files and not os.path.isabs(path) and not os.path.exists(path):
            beside = os.path.join(os.path.dirname(self.files[-1]), path)
            if os.path.exists(beside):
                raise StartupError(f"{label} ({where}) does not exist in the current folder: PETSc reads a "
                                   f"relative name from the current folder, not from beside "
                                   f"{shown(self.files[-1], None)}; give {shown(beside, None)}")
        if os.path.abspath(path) in map(os.path.abspath, self.files):
            raise StartupError(f"{label} includes itself (through -options_file)")
        if len(self.files) > MAX_DEPTH:
            raise StartupError(f"{label} ({where}) is nested more than {MAX_DEPTH} options files deep")
        return path, label

    def options_file(self, name, where, required=True):
        """PetscOptionsInsertFile: a YAML file by its name or first bytes, else lines."""
        path, label = self.nested(name, where, "options file")
        yaml = path.endswith(":yaml")
        if yaml:
            path = path[:-len(":yaml")]
        if not required and not os.path.isfile(path):
            return
        if yaml or path.endswith((".yaml", ".yml", ".json")):
            return self.yaml_file(path, where, resolved=True)
        text = self.text_of(path, label)
        if text.startswith(("%YAML ", "---")):
            return self.yaml_file(path, where, resolved=True)
        self.files.append(path)
        try:
            self.lines(text, shown(path, None))
        finally:
            self.files.pop()

    def lines(self, text, shown_path):
        """The lines of an options file (PetscOptionsInsertFilePetsc): its aliases first, then
        its options in order, read as a string of words (PetscOptionsInsertString)."""
        words, wheres, aliases = [], [], []
        for number, line in enumerate(text.split("\n"), start=1):
            where = f"options file {shown_path}, line {number}"
            line = line.split("#", 1)[0].replace("\t", " ").replace("\r", " ")
            bad = next((c for c in line if not c.isprintable()), None)
            if bad is not None:
                raise StartupError(f"{where}: a control character ({shown(bad)}) in the line")
            found = petsc_words(line)
            if found and found[0][0] == "":
                found = found[1:]
            if not found:
                continue
            for word, quoted, closed in found:
                if not closed:
                    raise StartupError(f"{where}: a double quote without its closing one (a '#' starts a "
                                       f"comment, also inside quotes)")
                if '"' in word:
                    raise StartupError(f"{where}: a double quote inside '{shown(word)}': PETSc reads quotes only "
                                       f"around a whole value")
            first = found[0][0]
            if first.lower() == "alias":
                if len(found) < 3 or not all(valid_key(w) for w, _, _ in found[1:3]):
                    raise StartupError(f"{where}: 'alias' needs two options, alias -new -old (found "
                                       f"'{shown(' '.join(w for w, _, _ in found))}')")
                if len(found) > 3:
                    raise StartupError(f"{where}: unexpected word '{shown(found[3][0])}' after alias "
                                       f"{found[1][0]} {found[2][0]}")
                aliases.append((found[1][0], found[2][0], where))
                continue
            if not first.startswith("-"):
                raise StartupError(f"{where}: expected '-option value', found '{shown(first, 40)}'")
            if not valid_key(first):
                raise StartupError(f"{where}: '{shown(first, 40)}' is not an option: an option is '-' and a "
                                   f"letter (-name value)")
            if len(found) > 1 and valid_key(found[1][0]):
                raise StartupError(f"{where}: two options on one line ({shown(first)} {shown(found[1][0])}): "
                                   f"one option per line, and a value may not begin with '-' and a letter")
            if len(found) > 2:
                raise self.stray(found[2][0], (first, found[1][0]), where, True)
            for word, _, _ in found[:2]:
                words.append(word)
                wheres.append(where)
        for new, old, where in aliases:
            if len(self.aliases) >= MAX_ALIASES:
                raise StartupError(f"{where}: more than {MAX_ALIASES} aliases (PETSc's limit)")
            self.aliases[new[1:].lower()] = old[1:]
        # an empty value ("") is no value: PETSc drops it
        kept = [(w, wh) for w, wh in zip(words, wheres) if w != ""]
        self.words([w for w, _ in kept], lambda i: kept[i][1], file_words=True)

    # ------------------------------------------------------------ YAML
    def yaml_file(self, name, where, resolved=False):
        """PetscOptionsInsertFileYAML (the file is required)."""
        path, label = (name, f"options file {shown(name, None)}") if resolved else \
            self.nested(name, where, "YAML options file")
        text = self.text_of(path, label)
        self.files.append(path)
        try:
            self.yaml_text(text, label)
        finally:
            self.files.pop()

    def yaml_text(self, text, label):
        """YAML options as PETSc reads them (PetscParseLayerYAML): each document a mapping of
        option names to a value, a list (joined by commas) or a mapping (its keys prefixed).
        Checked with PyYAML when it is installed."""
        try:
            import yaml
        except ImportError:
            return
        loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
        try:
            for document in yaml.compose_all(text, Loader=loader):
                self.yaml_layer(yaml, document, label)
        except yaml.YAMLError as exc:
            mark = getattr(exc, "problem_mark", None)
            line = f", line {mark.line + 1}" if mark is not None else ""
            raise StartupError(f"{label}{line}: not valid YAML ({getattr(exc, 'problem', None) or exc})") from None

    def yaml_layer(self, yaml, node, label):
        if node is None or (isinstance(node, yaml.ScalarNode) and node.value == ""):
            return
        line = f"{label}, line {node.start_mark.line + 1}"
        if not isinstance(node, yaml.MappingNode):
            raise StartupError(f"{line}: expected a mapping of option names to values")
        for key, value in node.value:
            if not isinstance(key, yaml.ScalarNode):
                raise StartupError(f"{line}: an option name must be a plain word")
            name = key.value
            if name == "<<":
                items = value.value if isinstance(value, yaml.SequenceNode) else [value]
                for item in items:
                    if not isinstance(item, yaml.MappingNode):
                        raise StartupError(f"{line}: a merge key '<<' needs mappings")
                    self.yaml_layer(yaml, item, label)
                continue
            if name.startswith("$$"):
                if (value.tag or "").endswith("!include") and isinstance(value, yaml.ScalarNode):
                    self.yaml_file(value.value, line)
                continue
            if isinstance(value, yaml.ScalarNode):
                self.set("-" + name, value.value or None, line)
            elif isinstance(value, yaml.SequenceNode):
                for item in value.value:
                    if isinstance(item, yaml.MappingNode):
                        if len(item.value) > 1:
                            raise StartupError(f"{line}: a list item of '{shown(name)}' may hold one key: value pair")
                        self.push(name + "_", line)
                        self.yaml_layer(yaml, item, label)
                        self.pop(line)
                    elif not isinstance(item, yaml.ScalarNode):
                        raise StartupError(f"{line}: the list of '{shown(name)}' may hold values and mappings")
                self.set("-" + name, "list", line)
            elif isinstance(value, yaml.MappingNode):
                self.push(name + "_", line)
                self.yaml_layer(yaml, value, label)
                self.pop(line)


def read_options(argv, environ=None):
    """Read every source of PETSc's options at its start (see the module's docstring), as
    PETSc would; returns the OptionsReader (its names), or raises StartupError."""
    environ = os.environ if environ is None else environ
    args = [a for a in argv[1:] if a]
    reader = OptionsReader(environ)
    skip = next((is_true(args[i + 1] if i + 1 < len(args) and args[i + 1][:1] != "-" else None)
                 for i in range(len(args) - 1, -1, -1) if args[i].lower() == "-skip_petscrc"), False)
    if not skip:
        home = environ.get("HOME")
        for rc in ([os.path.join(home, ".petscrc")] if home else []) + [".petscrc", "petscrc"]:
            reader.options_file(rc, rc, required=False)
    reader.environment()
    reader.command_line(argv[1:])
    return reader.finish()
