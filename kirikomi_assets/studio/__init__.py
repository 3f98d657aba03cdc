"""The live tuning studio: a local web page that draws the band live in WebGL2, pixel-matched to the reference
renderer, with a control for every parameter, the sphere, the views, animation, live checks and Save.

* :mod:`.session` — the asset, its setup and the page's glTF copy; refit, live checks and Save through the
  library functions ``process`` uses;
* :mod:`.server` — the token-guarded 127.0.0.1 server;
* ``static/`` — the page (``studio.html``/``studio.js``), the reusable ES module ``kirikomi_highlight.js``
  (a three.js GLTFLoader plugin for the ``KIRIKOMI_hair_highlight`` extension) with its minimal example page
  ``example.html``, and the vendored three.js and @pixiv/three-vrm (MIT; ``refresh_vendor.sh`` refreshes them
  from npm);
* :mod:`.browser` — headless Chromium through Playwright, for the tests, ``kirikomi bench studio`` and the
  README screenshot.
"""
