<?xml version="1.0" encoding="utf-8"?>
<!-- Memory measurement: two large plates that emit and reflect nothing or
     emit only (no rows), and one tiny reflective triangle between them (one
     row), so that compute at millions of patches costs little time. -->
<scene>
  <head>
    <objectdef name="bottom">
      <triangleset name="bottom" emission="1,1,1" reflectivity="0,0,0">
        <triangle>
          <vertex x="0" y="0" z="0"/>
          <vertex x="1" y="0" z="0"/>
          <vertex x="1" y="1" z="0"/>
        </triangle>
        <triangle>
          <vertex x="0" y="0" z="0"/>
          <vertex x="1" y="1" z="0"/>
          <vertex x="0" y="1" z="0"/>
        </triangle>
      </triangleset>
    </objectdef>
    <objectdef name="top">
      <triangleset name="top" reflectivity="0,0,0">
        <triangle>
          <vertex x="0" y="0" z="1"/>
          <vertex x="0" y="1" z="1"/>
          <vertex x="1" y="1" z="1"/>
        </triangle>
        <triangle>
          <vertex x="0" y="0" z="1"/>
          <vertex x="1" y="1" z="1"/>
          <vertex x="1" y="0" z="1"/>
        </triangle>
      </triangleset>
    </objectdef>
    <objectdef name="speck">
      <triangleset name="speck" reflectivity=".5,.5,.5">
        <triangle>
          <vertex x=".5" y=".5" z=".5"/>
          <vertex x=".5" y=".5001" z=".5"/>
          <vertex x=".5001" y=".5" z=".5"/>
        </triangle>
      </triangleset>
    </objectdef>
  </head>
  <body>
    <object name="bottom"/>
    <object name="top"/>
    <object name="speck"/>
  </body>
</scene>
