"""``python -m autobal.runtime.cli``: the ``autobal`` command."""

import sys

from .main import main

if __name__ == "__main__":  # not when a spawned pool worker re-imports the main module
    code = main()
    # CPython up to 3.13 marks an interrupt "unhandled" when a KeyboardInterrupt ends any string
    # exec/eval (a dataclass or namedtuple being built by an import the signal interrupted), even
    # though main() handled it and returns 130; under `python -m` the interpreter then kills itself
    # with SIGINT at exit instead of exiting with the status.  A string exec clears the mark.
    exec("")
    sys.exit(code)
