"""Apps: thin command-line and window programs that compose library calls (python -m taichidem.apps.NAME).

Not to be confused with the repository's top-level ``apps/`` folder: that one holds small
example scenes (plain scripts against ``import taichidem as td``, not part of the package);
these are the installed programs (the biaxial study, the accuracy and stability studies, the
figures, the LAMMPS export, the live window, the viewer of saved frames).
"""
