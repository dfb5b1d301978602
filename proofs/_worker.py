"""``python -m beambots_proofs._worker``: one process of the systematic mutation.

A module of its own (the package never imports it), so running it with ``-m`` does not
execute a module the package has already imported.
"""

from ._systematic import worker_main

if __name__ == "__main__":
    worker_main()
