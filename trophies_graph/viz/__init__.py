"""Pictures of estimates: matplotlib figures (:mod:`.plots`), reprojection videos
(:mod:`.reprojection`), the browser viewer (:mod:`.viewer`, extra ``viewer``; ``trophies-graph
view``), headless-Chromium screenshots (:mod:`.headless`) and the people's colours (:mod:`.colors`)."""
