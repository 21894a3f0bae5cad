// The lsgis web viewer: the mosaic COG read by HTTP range requests (OpenLayers' GeoTIFF source,
// geotiff.js underneath), footprints and track from GeoJSON, click -> the frames that see the place.
// The page (written by lsgis.web.write_site) holds its settings as JSON in #lsgis-site.
import Map from 'ol/Map.js';
import View from 'ol/View.js';
import Feature from 'ol/Feature.js';
import GeoJSON from 'ol/format/GeoJSON.js';
import GeoTIFF from 'ol/source/GeoTIFF.js';
import VectorSource from 'ol/source/Vector.js';
import TileLayer from 'ol/layer/WebGLTile.js';
import VectorLayer from 'ol/layer/Vector.js';
import Point from 'ol/geom/Point.js';
import {Fill, Stroke, Style, Circle} from 'ol/style.js';
import {ScaleLine, MousePosition, defaults as defaultControls} from 'ol/control.js';
import {createStringXY} from 'ol/coordinate.js';
import {register} from 'ol/proj/proj4.js';
import {get as getProjection} from 'ol/proj.js';
import proj4 from 'proj4';
import 'ol/ol.css';
import './style.css';

const site = JSON.parse(document.getElementById('lsgis-site').textContent);

// The survey's own CRS, so coordinates and the scale bar are in its units (pyproj's proj4 string).
proj4.defs(site.crs.code, site.crs.proj4);
register(proj4);
const projection = getProjection(site.crs.code);
projection.setExtent(site.extent);

const footprintStyle = new Style({stroke: new Stroke({color: 'rgba(255, 200, 0, 0.7)', width: 1})});
const selectedStyle = new Style({
  stroke: new Stroke({color: '#00e5ff', width: 2}),
  fill: new Fill({color: 'rgba(0, 229, 255, 0.08)'}),
});
const nadirStyle = new Style({
  image: new Circle({radius: 4, fill: new Fill({color: '#00e5ff'}), stroke: new Stroke({color: '#003', width: 1})}),
});
const clickStyle = new Style({
  image: new Circle({radius: 5, stroke: new Stroke({color: '#ff3df5', width: 2})}),
});
const trackStyle = new Style({stroke: new Stroke({color: 'rgba(255, 80, 80, 0.9)', width: 1.5})});

const mosaic = new TileLayer({
  source: new GeoTIFF({
    sources: [{url: site.mosaic}],
    projection,
    // Smaller blocks than geotiff.js's 64 KiB: a first view reads a few tiles, not whole blocks past them.
    sourceOptions: {blockSize: site.block_size},
    transition: 0,
  }),
});
const format = new GeoJSON({dataProjection: projection, featureProjection: projection});
const footprints = new VectorLayer({
  source: new VectorSource({url: site.footprints, format}),
  style: footprintStyle,
  visible: site.show_footprints,
});
const track = new VectorLayer({source: new VectorSource({url: site.track, format}), style: trackStyle});
const selection = new VectorLayer({source: new VectorSource(), zIndex: 10});

const position = document.getElementById('position');
const map = new Map({
  target: 'map',
  layers: [mosaic, footprints, track, selection],
  controls: defaultControls({attribution: false}).extend([
    new ScaleLine({bar: true, text: true, minWidth: 120}),
    new MousePosition({
      coordinateFormat: createStringXY(site.decimals),
      projection,
      target: position,
      placeholder: '&nbsp;',
    }),
  ]),
  view: new View({projection, extent: site.extent, constrainOnlyCenter: true, maxZoom: 30}),
});
map.getView().fit(site.extent);
document.getElementById('crs').textContent = site.crs.name;

/**
 * The frames whose footprint holds a map coordinate, nearest nadir (camera centre x, y) first.
 * @param {Array<number>} coordinate In the survey's CRS.
 * @return {Array<Object>} Each footprint's properties and `distance_m`.
 */
function framesAt(coordinate) {
  const [x, y] = coordinate;
  const hits = footprints.getSource().getFeaturesAtCoordinate(coordinate).map((f) => {
    const p = f.getProperties();
    return {feature: f, index: p.index, image: p.image, thumb: p.thumb, x: p.x, y: p.y,
      altitude: p.altitude, heading: p.heading, distance_m: Math.hypot(p.x - x, p.y - y)};
  });
  hits.sort((a, b) => a.distance_m - b.distance_m || a.index - b.index);
  return hits;
}

const panel = document.getElementById('frames');
function showFrames(coordinate) {
  const hits = framesAt(coordinate);
  const source = selection.getSource();
  source.clear();
  panel.replaceChildren();
  const head = document.createElement('h2');
  head.textContent = hits.length
    ? `${hits.length} frame${hits.length > 1 ? 's' : ''} at ${createStringXY(site.decimals)(coordinate)}`
    : `No frame sees ${createStringXY(site.decimals)(coordinate)}`;
  panel.append(head);
  const here = new Feature(new Point(coordinate));
  here.setStyle(clickStyle);
  source.addFeature(here);
  hits.forEach((hit, rank) => {
    const outline = new Feature(hit.feature.getGeometry());
    outline.setStyle(selectedStyle);
    source.addFeature(outline);
    if (rank === 0) {
      const nadir = new Feature(new Point([hit.x, hit.y]));
      nadir.setStyle(nadirStyle);
      source.addFeature(nadir);
    }
    const item = document.createElement('figure');
    item.className = 'frame';
    item.dataset.index = hit.index;
    if (hit.thumb) {
      const img = document.createElement('img');
      img.src = hit.thumb;
      img.alt = hit.image;
      img.loading = 'lazy';
      item.append(img);
    }
    const caption = document.createElement('figcaption');
    caption.textContent = `#${hit.index} ${hit.image} · ${hit.distance_m.toFixed(2)} m from nadir` +
      ` · alt ${hit.altitude.toFixed(2)} m`;
    item.append(caption);
    panel.append(item);
  });
  panel.hidden = false;
  window.lsgis.shown += 1;
}
map.on('singleclick', (event) => showFrames(event.coordinate));

document.getElementById('toggle-footprints').checked = site.show_footprints;
document.getElementById('toggle-footprints').addEventListener('change', (e) => footprints.setVisible(e.target.checked));
document.getElementById('toggle-track').addEventListener('change', (e) => track.setVisible(e.target.checked));

// For scripts and tests driving the page: the map, its layers, and the click query.
window.lsgis = {map, layers: {mosaic, footprints, track, selection}, framesAt, showFrames, site, shown: 0};
