"""Ingest new unlabelled stereo pairs from an inbox into the DVC-tracked ``pairs:`` folder: the one home of the ingest.

Layout::

    INBOX/left/<name>, INBOX/right/<name>        new pairs, matched by file name
    TARGET/left/<pair_id><ext>, TARGET/right/…   accepted pairs (``pairs:TARGET`` reads them)
    TARGET/manifest.parquet                      one row an accepted pair (``tables.INGESTED_SCHEMA``)
    QUARANTINE/<side>/<digest><ext>              rejected files, never under their inbox name
    QUARANTINE/rejected.parquet                  why each was rejected (``tables.QUARANTINE_SCHEMA``)
    TARGET/../.TARGET.ingest/                    journal + staging copies (outside the tracked folder)

``pair_id`` is :func:`ucfnet.data.pairs.pair_id_for` (content hash of both images), so the file
names in TARGET are the ids every stage uses, and an inbox name never decides a destination path.

Crash safety: accepted pairs are first copied (without following links) into a staging folder and
validated there; a journal naming them is written atomically; then each copy is renamed into place,
the manifest is rewritten atomically, and only then are the inbox files removed. A run that finds
a journal finishes that batch before looking at the inbox, so a crash at any point loses nothing
and duplicates nothing, and a pair that really is sent twice is still quarantined as a duplicate.

The modules, by concern (this package imports none of them itself):

* :mod:`~ucfnet.ingest.paths` — where an ingest reads and writes, its errors;
* :mod:`~ucfnet.ingest.tables` — the manifest and quarantine tables and their reader;
* :mod:`~ucfnet.ingest.scan` — list the inbox (no link followed, no image read);
* :mod:`~ucfnet.ingest.validate` — staging copies, decoding, size and duplicate checks;
* :mod:`~ucfnet.ingest.commit` — the journal, placing, the manifest, recovery;
* :mod:`~ucfnet.ingest.track` — ``dvc add`` of a committed batch;
* :mod:`~ucfnet.ingest.quarantine` — rejected entries and why;
* :mod:`~ucfnet.ingest.run` — one run (:func:`~ucfnet.ingest.run.ingest_inbox`), the order of the steps.

``flows/ingest.py`` is the Prefect wrapper: each step a task, a summary artifact, the event, the pipeline.
"""
