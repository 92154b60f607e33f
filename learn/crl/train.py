"""``python -m learn.crl.train``: CRL pretraining from the command line (``learn.crl.run.main``; ``--help`` lists
the flags). The command's module holds nothing else: the trainer is ``learn/crl/trainer.py``, evaluation
``learn/crl/evaluate.py``, the loop around them ``learn/crl/run.py``; ``python -m learn.crl`` is the same command.
"""

from learn.crl.run import main

if __name__ == "__main__":
    main()
