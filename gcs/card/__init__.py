"""The flight-test card: steps with pass criteria (``card``), run against a session
(``runner``), the live time-to-accuracy forecast (``tracker``), the station's card
service (``service``), its REST routes (``rest``) and ``gcs card run`` (``headless``)."""
