"""`python -m gesturegen ...` (also what `torchrun -m gesturegen train ...` runs)."""

from gesturegen.cli import main

if __name__ == "__main__":
    main(prog_name="gesturegen")
