"""``python -m learn.crl``: CRL pretraining from the command line, the same command as ``python -m learn.crl.train``
(both run ``learn.crl.run.main``; ``--help`` lists the flags)."""

from learn.crl.run import main

if __name__ == "__main__":
    main()
