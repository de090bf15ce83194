<?xml version="1.0" encoding="utf-8"?>
<!-- The Cornell box as published by the Cornell Program of Computer Graphics:
     millimetres, y up, open towards -z where the camera stands. Each face is a
     quadrilateral in the published vertex order, written as a strip (triangle
     P0 P1 P3, then trianglenext P2, giving P1 P2 P3). Checked: in the
     published order every wall, the ceiling and the light already face into
     the box and the blocks' faces outwards (normal (v1-v0)x(v2-v0),
     counter-clockwise front), so no face is reversed. Materials are the usual RGB reduction of the measured spectra; the
     light's emission is the published radiance 17,12,4 used as given. The
     light hangs 0.1 mm below the ceiling, which it covers. The blocks have no
     bottom face, as published. -->
<scene>
  <head>
    <camera eye="278,273,-800" target="278,273,0" up="0,1,0" fov="39.3"/>
    <objectdef name="floor">
      <triangleset name="floor" reflectivity=".725,.71,.68">
        <triangle>
          <vertex x="552.8" y="0" z="0"/>
          <vertex x="0" y="0" z="0"/>
          <vertex x="549.6" y="0" z="559.2"/>
        </triangle>
        <trianglenext>
          <vertex x="0" y="0" z="559.2"/>
        </trianglenext>
      </triangleset>
    </objectdef>
    <objectdef name="ceiling">
      <triangleset name="ceiling" reflectivity=".725,.71,.68">
        <triangle>
          <vertex x="556" y="548.8" z="0"/>
          <vertex x="556" y="548.8" z="559.2"/>
          <vertex x="0" y="548.8" z="0"/>
        </triangle>
        <trianglenext>
          <vertex x="0" y="548.8" z="559.2"/>
        </trianglenext>
      </triangleset>
    </objectdef>
    <objectdef name="back-wall">
      <triangleset name="back-wall" reflectivity=".725,.71,.68">
        <triangle>
          <vertex x="549.6" y="0" z="559.2"/>
          <vertex x="0" y="0" z="559.2"/>
          <vertex x="556" y="548.8" z="559.2"/>
        </triangle>
        <trianglenext>
          <vertex x="0" y="548.8" z="559.2"/>
        </trianglenext>
      </triangleset>
    </objectdef>
    <objectdef name="right-wall">
      <triangleset name="right-wall" reflectivity=".14,.45,.091">
        <triangle>
          <vertex x="0" y="0" z="559.2"/>
          <vertex x="0" y="0" z="0"/>
          <vertex x="0" y="548.8" z="559.2"/>
        </triangle>
        <trianglenext>
          <vertex x="0" y="548.8" z="0"/>
        </trianglenext>
      </triangleset>
    </objectdef>
    <objectdef name="left-wall">
      <triangleset name="left-wall" reflectivity=".63,.065,.05">
        <triangle>
          <vertex x="552.8" y="0" z="0"/>
          <vertex x="549.6" y="0" z="559.2"/>
          <vertex x="556" y="548.8" z="0"/>
        </triangle>
        <trianglenext>
          <vertex x="556" y="548.8" z="559.2"/>
        </trianglenext>
      </triangleset>
    </objectdef>
    <objectdef name="light">
      <triangleset name="light" emission="17,12,4" reflectivity=".78,.78,.78">
        <triangle>
          <vertex x="343" y="548.7" z="227"/>
          <vertex x="343" y="548.7" z="332"/>
          <vertex x="213" y="548.7" z="227"/>
        </triangle>
        <trianglenext>
          <vertex x="213" y="548.7" z="332"/>
        </trianglenext>
      </triangleset>
    </objectdef>
    <objectdef name="short-block">
      <triangleset name="short-block" reflectivity=".725,.71,.68">
        <triangle>
          <vertex x="130" y="165" z="65"/>
          <vertex x="82" y="165" z="225"/>
          <vertex x="290" y="165" z="114"/>
        </triangle>
        <trianglenext>
          <vertex x="240" y="165" z="272"/>
        </trianglenext>
        <triangle>
          <vertex x="290" y="0" z="114"/>
          <vertex x="290" y="165" z="114"/>
          <vertex x="240" y="0" z="272"/>
        </triangle>
        <trianglenext>
          <vertex x="240" y="165" z="272"/>
        </trianglenext>
        <triangle>
          <vertex x="130" y="0" z="65"/>
          <vertex x="130" y="165" z="65"/>
          <vertex x="290" y="0" z="114"/>
        </triangle>
        <trianglenext>
          <vertex x="290" y="165" z="114"/>
        </trianglenext>
        <triangle>
          <vertex x="82" y="0" z="225"/>
          <vertex x="82" y="165" z="225"/>
          <vertex x="130" y="0" z="65"/>
        </triangle>
        <trianglenext>
          <vertex x="130" y="165" z="65"/>
        </trianglenext>
        <triangle>
          <vertex x="240" y="0" z="272"/>
          <vertex x="240" y="165" z="272"/>
          <vertex x="82" y="0" z="225"/>
        </triangle>
        <trianglenext>
          <vertex x="82" y="165" z="225"/>
        </trianglenext>
      </triangleset>
    </objectdef>
    <objectdef name="tall-block">
      <triangleset name="tall-block" reflectivity=".725,.71,.68">
        <triangle>
          <vertex x="423" y="330" z="247"/>
          <vertex x="265" y="330" z="296"/>
          <vertex x="472" y="330" z="406"/>
        </triangle>
        <trianglenext>
          <vertex x="314" y="330" z="456"/>
        </trianglenext>
        <triangle>
          <vertex x="423" y="0" z="247"/>
          <vertex x="423" y="330" z="247"/>
          <vertex x="472" y="0" z="406"/>
        </triangle>
        <trianglenext>
          <vertex x="472" y="330" z="406"/>
        </trianglenext>
        <triangle>
          <vertex x="472" y="0" z="406"/>
          <vertex x="472" y="330" z="406"/>
          <vertex x="314" y="0" z="456"/>
        </triangle>
        <trianglenext>
          <vertex x="314" y="330" z="456"/>
        </trianglenext>
        <triangle>
          <vertex x="314" y="0" z="456"/>
          <vertex x="314" y="330" z="456"/>
          <vertex x="265" y="0" z="296"/>
        </triangle>
        <trianglenext>
          <vertex x="265" y="330" z="296"/>
        </trianglenext>
        <triangle>
          <vertex x="265" y="0" z="296"/>
          <vertex x="265" y="330" z="296"/>
          <vertex x="423" y="0" z="247"/>
        </triangle>
        <trianglenext>
          <vertex x="423" y="330" z="247"/>
        </trianglenext>
      </triangleset>
    </objectdef>
  </head>
  <body>
    <object name="floor"/>
    <object name="ceiling"/>
    <object name="back-wall"/>
    <object name="right-wall"/>
    <object name="left-wall"/>
    <object name="light"/>
    <object name="short-block"/>
    <object name="tall-block"/>
  </body>
</scene>
